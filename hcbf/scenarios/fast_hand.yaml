# A fast hand approach (1.5 m/s) seen by a 30 Hz camera with 100 ms latency (docs/results.md).
# The arm holds its pose; the hand (strict, priority 0) shoots in from 0.6 m and stops where it
# would touch the Franka Hand. Run with perception.margin reaction (default), legacy or none.
name: fast_hand
duration: 2.0
dt: 0.005
trajectory: {type: hold, position: [0.47, 0.0, 0.52]}
robot: {geometry: fr3_hand}
perception: {rate_hz: 30, latency_s: 0.1, noise_m: 0.0}
obstacles:
  - name: right_hand
    priority: 0
    radius: 0.05
    motion: {type: waypoints, points: [[0, 1.05, 0.0, 0.5], [0.5, 1.05, 0.0, 0.5], [0.9, 0.45, 0.0, 0.45]]}

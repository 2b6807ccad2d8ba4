# The quick-start demo (scripts/run.sh): the FR3 with a Franka Hand circles over the table while
# a person across the table leans in and reaches towards the tool twice with the right hand.
# Services' defaults: barrier geometry fr3_hand, epsilon 0.02 m, reaction-time separation.
# Unlike the paper's Table 2 spheres (built-ins easy/medium/hard) nobody chases the end effector,
# so the arm keeps working and only yields when the hand comes close.
name: demo
duration: 20.0
dt: 0.01
trajectory: {type: circle_xy, center: [0.45, 0.0, 0.45], radius: 0.1, period: 8.0}
robot: {geometry: fr3_hand}
environment:
  - {type: plane, name: table, normal: [0, 0, 1], point: [0, 0, 0]}
obstacles:
  - name: head
    priority: 0
    radius: 0.12
    motion: {type: waypoints, points: [[0, 1.0, 0.1, 0.8], [6, 0.9, 0.05, 0.75], [9, 0.85, 0.0, 0.72],
                                       [13, 0.95, 0.1, 0.78], [20, 1.0, 0.1, 0.8]]}
  - name: right_hand
    priority: 1
    radius: 0.06
    motion: {type: waypoints, points: [[0, 0.9, -0.3, 0.3], [3, 0.9, -0.3, 0.3], [5, 0.66, -0.12, 0.42],
                                       [7, 0.66, -0.12, 0.42], [9, 0.9, -0.3, 0.3], [12, 0.9, -0.3, 0.3],
                                       [14, 0.62, 0.08, 0.45], [16, 0.62, 0.08, 0.45], [18, 0.9, -0.3, 0.3]]}
  - name: left_hand
    priority: 2
    radius: 0.06
    motion: {type: waypoints, points: [[0, 0.9, 0.35, 0.3], [20, 0.88, 0.3, 0.32]]}

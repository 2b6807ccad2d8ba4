# The rogue scenario's cell (hcbf.ops.rogue, tests/integration/test_ops.py): the FR3 + hand circles
# over the table next to a person who stands still, head beside the circle. A static person
# makes d_min a measure of the arm's motion alone (in `hard`, the chasing spheres walk into an
# arm that stops, whatever the cause of the stop).
name: static_head
duration: 30.0
dt: 0.01
trajectory: {type: circle_xy, center: [0.45, 0.0, 0.45], radius: 0.1, period: 6.0}
robot: {geometry: fr3_hand}
environment:
  - {type: plane, name: table, normal: [0, 0, 1], point: [0, 0, 0]}
obstacles:
  - {name: head, priority: 0, radius: 0.12, motion: {type: static, start: [0.45, 0.32, 0.5]}}
  - {name: right_hand, priority: 1, radius: 0.06, motion: {type: static, start: [0.75, -0.3, 0.3]}}

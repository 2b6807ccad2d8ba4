# Barrier geometry of the FR3, as data (shared/robot/geometry.py reads it; docs/geometry.md explains it).
#
# presets: name -> {description, margin, primitives}. A primitive is in the frame of `link`
#   (fr3_link0..fr3_link7 = the Craig DH frames, fr3_hand = the flange rotated -pi/4 about z,
#   tool = the flange frame):
#     {type: sphere,  link, name, center: [x, y, z], radius}
#     {type: capsule, link, name, a: [x, y, z], b: [x, y, z], radius}
#     {type: box,     link, name, center, half_extents: [ex, ey, ez], axes: [[..], [..], [..]]}
#   fr3_hand / fr3_flange: each capsule of `reference` below, its radius + `margin` (0.02 m: the
#   coarse capsules are not the housing's exact surface; Franka itself adds 0.03 m for its
#   self-collision checks). `hcbf robot coverage` checks every reference surface point is inside.
# reference: Franka's coarse collision capsules (franka_description's FR3 and Hand) in their own form:
#   centre in the link frame, axis, radius, length between the end-sphere centres, and the yaw
#   (rad, about z) of the frame they are given in (link7's capsules are in a frame rotated +pi/4).
presets:
  paper:
    description: 'The paper''s model: one sphere per link midpoint for links 2-7 (radii our choice; the paper states
      none). Keeps the Table 3 / Table 1 reproduction exact. Does NOT enclose the real robot (hcbf robot coverage
      --preset paper).'
    primitives:
    - type: sphere
      link: fr3_link2
      name: fr3_link2
      center: [0.0, -0.158, 0.0]
      radius: 0.09
    - type: sphere
      link: fr3_link3
      name: fr3_link3
      center: [0.04125, 0.0, 0.0]
      radius: 0.08
    - type: sphere
      link: fr3_link4
      name: fr3_link4
      center: [-0.04125, 0.192, 0.0]
      radius: 0.09
    - type: sphere
      link: fr3_link5
      name: fr3_link5
      center: [0.0, 0.0, 0.0]
      radius: 0.08
    - type: sphere
      link: fr3_link6
      name: fr3_link6
      center: [0.044, 0.0, 0.0]
      radius: 0.07
    - type: sphere
      link: fr3_link7
      name: fr3_link7
      center: [0.0, 0.0, 0.0535]
      radius: 0.06
  fr3_hand:
    description: Franka's coarse capsules of links 0-7 and the Franka Hand at its standard mounting, every radius
      +0.02 m. Default of the services, hcbf up and new scenarios.
    margin: 0.02
    primitives:
    - type: capsule
      link: fr3_link0
      name: fr3_link0
      a: [-0.09, 0.0, 0.06]
      b: [-0.06, 0.0, 0.06]
      radius: 0.08
    - type: capsule
      link: fr3_link1
      name: fr3_link1
      a: [0.0, 0.0, -0.333]
      b: [0.0, 0.0, -0.05]
      radius: 0.08
    - type: capsule
      link: fr3_link2
      name: fr3_link2
      a: [0.0, 0.0, -0.06]
      b: [0.0, 0.0, 0.06]
      radius: 0.08
    - type: capsule
      link: fr3_link3
      name: fr3_link3
      a: [0.0, 0.0, -0.22]
      b: [0.0, 0.0, -0.07]
      radius: 0.08
    - type: capsule
      link: fr3_link4
      name: fr3_link4
      a: [0.0, 0.0, -0.06]
      b: [0.0, 0.0, 0.06]
      radius: 0.08
    - type: capsule
      link: fr3_link5
      name: fr3_link5
      a: [0.0, 0.0, -0.31]
      b: [0.0, 0.0, -0.21]
      radius: 0.08
    - type: capsule
      link: fr3_link5
      name: fr3_link5_front
      a: [0.0, 0.08, -0.2]
      b: [0.0, 0.08, -0.06]
      radius: 0.045
    - type: capsule
      link: fr3_link6
      name: fr3_link6
      a: [0.0, 0.0, -0.07]
      b: [0.0, 0.0, 0.01]
      radius: 0.07
    - type: capsule
      link: fr3_link7
      name: fr3_link7
      a: [0.0, 0.0, -0.06]
      b: [0.0, 0.0, 0.08]
      radius: 0.06
    - type: capsule
      link: fr3_link7
      name: fr3_link7_flange_side
      a: [0.038891, 0.038891, 0.082]
      b: [0.045962, 0.045962, 0.082]
      radius: 0.05
    - type: capsule
      link: fr3_hand
      name: fr3_hand_body
      a: [0.0, -0.05, 0.04]
      b: [0.0, 0.05, 0.04]
      radius: 0.06
    - type: capsule
      link: fr3_hand
      name: fr3_hand_fingers
      a: [0.0, -0.05, 0.1]
      b: [0.0, 0.05, 0.1]
      radius: 0.04
  fr3_flange:
    description: As fr3_hand without the hand (bare flange); add a gripper or part with a tool entry.
    margin: 0.02
    primitives:
    - type: capsule
      link: fr3_link0
      name: fr3_link0
      a: [-0.09, 0.0, 0.06]
      b: [-0.06, 0.0, 0.06]
      radius: 0.08
    - type: capsule
      link: fr3_link1
      name: fr3_link1
      a: [0.0, 0.0, -0.333]
      b: [0.0, 0.0, -0.05]
      radius: 0.08
    - type: capsule
      link: fr3_link2
      name: fr3_link2
      a: [0.0, 0.0, -0.06]
      b: [0.0, 0.0, 0.06]
      radius: 0.08
    - type: capsule
      link: fr3_link3
      name: fr3_link3
      a: [0.0, 0.0, -0.22]
      b: [0.0, 0.0, -0.07]
      radius: 0.08
    - type: capsule
      link: fr3_link4
      name: fr3_link4
      a: [0.0, 0.0, -0.06]
      b: [0.0, 0.0, 0.06]
      radius: 0.08
    - type: capsule
      link: fr3_link5
      name: fr3_link5
      a: [0.0, 0.0, -0.31]
      b: [0.0, 0.0, -0.21]
      radius: 0.08
    - type: capsule
      link: fr3_link5
      name: fr3_link5_front
      a: [0.0, 0.08, -0.2]
      b: [0.0, 0.08, -0.06]
      radius: 0.045
    - type: capsule
      link: fr3_link6
      name: fr3_link6
      a: [0.0, 0.0, -0.07]
      b: [0.0, 0.0, 0.01]
      radius: 0.07
    - type: capsule
      link: fr3_link7
      name: fr3_link7
      a: [0.0, 0.0, -0.06]
      b: [0.0, 0.0, 0.08]
      radius: 0.06
    - type: capsule
      link: fr3_link7
      name: fr3_link7_flange_side
      a: [0.038891, 0.038891, 0.082]
      b: [0.045962, 0.045962, 0.082]
      radius: 0.05
reference:
- link: fr3_link0
  center: [-0.075, 0, 0.06]
  axis: x
  radius: 0.06
  length: 0.03
- link: fr3_link1
  center: [0, 0, -0.1915]
  axis: z
  radius: 0.06
  length: 0.283
- link: fr3_link2
  center: [0, 0, 0]
  axis: z
  radius: 0.06
  length: 0.12
- link: fr3_link3
  center: [0, 0, -0.145]
  axis: z
  radius: 0.06
  length: 0.15
- link: fr3_link4
  center: [0, 0, 0]
  axis: z
  radius: 0.06
  length: 0.12
- link: fr3_link5
  center: [0, 0, -0.26]
  axis: z
  radius: 0.06
  length: 0.1
- link: fr3_link5
  center: [0, 0.08, -0.13]
  axis: z
  radius: 0.025
  length: 0.14
- link: fr3_link6
  center: [0, 0, -0.03]
  axis: z
  radius: 0.05
  length: 0.08
- link: fr3_link7
  center: [0, 0, 0.01]
  axis: z
  radius: 0.04
  length: 0.14
  yaw: 0.785398163397
- link: fr3_link7
  center: [0.06, 0, 0.082]
  axis: x
  radius: 0.03
  length: 0.01
  yaw: 0.785398163397
- link: fr3_hand
  center: [0, 0, 0.04]
  axis: y
  radius: 0.04
  length: 0.1
- link: fr3_hand
  center: [0, 0, 0.1]
  axis: y
  radius: 0.02
  length: 0.1

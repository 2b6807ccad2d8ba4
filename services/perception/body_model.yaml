# Default body model: tracked keypoints -> prioritised spheres for the safety filter.
# Radii and priorities are justified in docs/perception.md (anthropometry and ISO/TS 15066
# body-region sensitivity). Priority 0 is strict (never relaxed); hands are the lowest level.
#
# A part is `count` spheres spread along the segment from the first to the last keypoint
# (one keypoint: a sphere on it). Each sphere's radius is `radius` plus half the length of
# its piece of the segment, so the spheres together cover the whole capsule of that radius,
# whatever the measured segment length. `fallback` lists cruder stand-ins, tried in order,
# when a keypoint of the part is missing (the head must never silently disappear).
parts:
  - name: head
    keypoints: [head]
    radius: 0.13
    priority: 0
    fallback:
      - {keypoints: [nose], radius: 0.16}
      - {keypoints: [neck], radius: 0.28}
  - name: neck
    keypoints: [neck]
    radius: 0.08
    priority: 1
  - name: torso
    keypoints: [neck, pelvis]
    count: 3
    radius: 0.15
    priority: 1
  - name: left_upper_arm
    keypoints: [left_shoulder, left_elbow]
    count: 2
    radius: 0.06
    priority: 2
  - name: right_upper_arm
    keypoints: [right_shoulder, right_elbow]
    count: 2
    radius: 0.06
    priority: 2
  - name: left_forearm
    keypoints: [left_elbow, left_wrist]
    count: 2
    radius: 0.05
    priority: 2
  - name: right_forearm
    keypoints: [right_elbow, right_wrist]
    count: 2
    radius: 0.05
    priority: 2
  - name: left_hand
    keypoints: [left_wrist, left_handtip]
    count: 2
    radius: 0.05
    priority: 3
    fallback:
      - {keypoints: [left_hand], radius: 0.10}
      - {keypoints: [left_wrist], radius: 0.13}
  - name: right_hand
    keypoints: [right_wrist, right_handtip]
    count: 2
    radius: 0.05
    priority: 3
    fallback:
      - {keypoints: [right_hand], radius: 0.10}
      - {keypoints: [right_wrist], radius: 0.13}

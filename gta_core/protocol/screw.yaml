# The evaluation's controllers for the screw (see spatula.yaml for how rows are scored).
skill: screw
description: Reach the screw's tip along its axis; then its head.
roles: [object]
axes:
  # The principal direction of the points within 3 cm of the midpoint of head and tip (the 6-8 cm shank),
  # more than 3 mm above the table (its depth noise stays out, the upper half of a 5 mm shank stays in),
  # signed head -> tip. A keypoint pair 6 cm apart turns a 5 mm transfer error into ~5 degrees; the
  # shank's line is measured directly.
  object.screw_axis: {principal_at: [head, tip], toward: [head, tip], radius: 0.03, min_height: 0.003}
steps:
  - name: tip
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.tip}
      - AxisAlign: {a1: gripper.z, a2: object.screw_axis}
  - name: head
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.head}

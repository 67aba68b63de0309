# The evaluation's controllers for the whisk (the paper's Figure B row): a lifted skill over one role,
# `object`. PosAlign rows score the grounded point against gt.json `keypoints.<name>.point` (cm);
# AxisAlign rows score the grounded axis against gt.json `axes.<name>` (degrees).
skill: whisk
description: Bring the gripper to the wires' tip, its z axis along the wires.
roles: [object]
axes:
  # The whisk's line measured on the target's depth: the principal direction of the points within 12 cm of
  # the midpoint of handle and tip (the handle and the wire cage, which share the centre line), more than
  # 3 mm above the table, signed neck -> tip. The truth is unit(tip - neck); a keypoint pair 6-10 cm apart
  # turns a transfer error of a few millimetres into several degrees, and from an RGB-only reference the
  # raised cage's keypoints are placed on the table. Chosen on the development seed (0): the median
  # tip_dir error went from 4.8 to 1.3 deg there (its floor on the true keypoints: 1.2 deg).
  object.tip_dir: {principal_at: [handle, tip], toward: [neck, tip], radius: 0.12, min_height: 0.003}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.tip}
      - AxisAlign: {a1: gripper.z, a2: object.tip_dir}

# The evaluation's controllers for the spatula (the paper's Figure B row): a lifted skill over one role,
# `object`. PosAlign rows score the grounded point against gt.json `keypoints.<name>.point` (cm);
# AxisAlign rows score the grounded axis against gt.json `axes.<name>` (degrees).
skill: spatula
description: Bring the gripper to the blade's tip, its z axis along the blade.
roles: [object]
axes:
  # What the spatula lies on: the support plane around the tip (RANSAC within 15 cm, the table dominates).
  object.up: {support_at: tip, radius: 0.15}
  # The blade's direction, in that plane: a spatula lies along one line from its grip to its tip, and that
  # baseline is about three times the neck-to-tip one, so the same keypoint error turns the axis a third as far
  # (the neck's keypoint also sits where the flat blade meets the rising neck). The truth, unit(tip - neck),
  # dips about 1.5 deg below the table plane, which stays as this recipe's floor.
  object.tip_dir: {from_keypoints: [handle, tip], project_onto: up}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.tip}
      - AxisAlign: {a1: gripper.z, a2: object.tip_dir}

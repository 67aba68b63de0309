# The evaluation's controllers for the whisk (the paper's Figure B row): a lifted skill over one role,
# `object`. PosAlign rows score the grounded point against gt.json `keypoints.<name>.point` (cm);
# AxisAlign rows score the grounded axis against gt.json `axes.<name>` (degrees).
skill: whisk
description: Bring the gripper to the wires' tip, its z axis along the wires.
roles: [object]
axes:
  # two keypoints on the wires' centre line
  object.tip_dir: {from_keypoints: [neck, tip]}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.tip}
      - AxisAlign: {a1: gripper.z, a2: object.tip_dir}

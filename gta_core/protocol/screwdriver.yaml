# The evaluation's controllers for the screwdriver (see spatula.yaml for how rows are scored).
skill: screwdriver
description: Reach the screwdriver's tip along its shaft.
roles: [object]
axes:
  # The principal direction of the points within 3 cm of the tip (the metal shaft, 7-15 cm long, ahead
  # of the handle), more than 3 mm above the table, signed handle -> tip.
  object.shaft_dir: {principal_at: tip, toward: [handle, tip], radius: 0.03, min_height: 0.003}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.tip}
      - AxisAlign: {a1: gripper.z, a2: object.shaft_dir}

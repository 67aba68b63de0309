# The evaluation's controllers for the screwdriver (see spatula.yaml for how rows are scored).
skill: screwdriver
description: Reach the screwdriver's tip along its shaft.
roles: [object]
axes:
  # The principal direction of the points within 5 cm of the tip (the metal shaft, 7-15 cm long, ahead
  # of the handle), more than 3 mm above the table, signed handle -> tip. Chosen on the development seed
  # (0) with 8 variants x 3 configurations: the recipe's floor on the true tips is 0.89 [0.64, 1.93] deg
  # at 5 cm against 1.50 [0.90, 3.29] at 3 cm (a 3 cm ball holds too few shaft points on a thin shaft),
  # and the protocol's median on seed 0 went from 1.42 to 0.78 deg.
  object.shaft_dir: {principal_at: tip, toward: [handle, tip], radius: 0.05, min_height: 0.003}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.tip}
      - AxisAlign: {a1: gripper.z, a2: object.shaft_dir}

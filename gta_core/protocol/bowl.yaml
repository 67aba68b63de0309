# The evaluation's controllers for the bowl (see spatula.yaml for how rows are scored).
skill: bowl
description: Reach the inner bottom centre, along its normal.
roles: [object]
axes:
  # the surface normal at the inner bottom centre
  object.up: {normal_at: center, radius: 0.015}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.center}
      - AxisAlign: {a1: gripper.z, a2: object.up}

# The evaluation's controllers for the plate with a hole (see spatula.yaml for how rows are scored).
skill: plate_hole
description: Reach the hole along its axis.
roles: [object]
axes:
  # the surface normal of the plate's top around the hole
  object.hole_axis: {normal_at: hole, radius: 0.03}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.hole}
      - AxisAlign: {a1: gripper.z, a2: object.hole_axis}

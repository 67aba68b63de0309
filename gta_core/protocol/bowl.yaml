# The evaluation's controllers for the bowl (see spatula.yaml for how rows are scored).
skill: bowl
description: Reach the inner bottom centre, along its normal.
roles: [object]
axes:
  # The inner bottom's normal, measured as the normal of what the bowl stands on (RANSAC over the points
  # within 15 cm of the centre: the table ring around the bowl dominates), as for the mug. The inner bottom is
  # a small concave patch, partly hidden by the rim from most viewpoints, so its own PCA normal is noisy: on
  # the development seed (0) the recipe's floor on the true centres was 1.4 deg median with a 1.5 cm normal
  # and is 0.02 deg this way, and the protocol's median went from 2.78 to 0.02 deg. A bowl that does not
  # stand on a table is not measured by this recipe.
  object.up: {support_at: center, radius: 0.15}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.center}
      - AxisAlign: {a1: gripper.z, a2: object.up}

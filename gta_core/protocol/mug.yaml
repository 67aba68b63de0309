# The evaluation's controllers for the mug (see spatula.yaml for how rows are scored).
skill: mug
description: Pour from the rim, upright; then reach the handle.
roles: [object]
axes:
  # The normal of the support plane around the mug (RANSAC over the points within 15 cm of the rim: the
  # table ring around the base dominates). The mug's inner bottom is hidden from most viewpoints, its walls
  # are curved and the rim is a 5 mm band, so a mug standing on a table is best measured by what it stands on.
  object.up: {support_at: rim, radius: 0.15}
  # The rim point is opposite the handle, so within the plane normal to `up`, up x (rim - handle) is the
  # direction the truth defines from `rim - center`, here from two surface keypoints (`center`, the centre
  # of the opening, is a point in the air that depth cannot lift).
  object.pour_dir: {from_keypoints: [handle, rim]}
  object.pour_axis: {cross: [up, pour_dir]}
steps:
  - name: pour
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.rim}
      - AxisAlign: {a1: gripper.z, a2: object.up}
      - AxisAlign: {a1: gripper.x, a2: object.pour_axis}
  - name: handle
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.handle}

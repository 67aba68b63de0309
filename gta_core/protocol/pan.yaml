# The evaluation's controllers for the pan (see spatula.yaml for how rows are scored).
skill: pan
description: Reach the scrape point on the flat inner bottom, aligned with its normal and the scraping direction.
roles: [object]
axes:
  # the surface normal at the scrape point `center` (the flat inner bottom)
  object.surface_normal: {normal_at: center, radius: 0.015}
  # handle -> center, projected onto that bottom plane
  object.scrape_dir: {from_keypoints: [handle, center], project_onto: surface_normal}
steps:
  - name: align
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: object.center}
      - AxisAlign: {a1: gripper.z, a2: object.surface_normal}
      - AxisAlign: {a1: gripper.x, a2: object.scrape_dir}

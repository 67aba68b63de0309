# Scraping: grasp the spatula by its handle, tilt its tip 45 deg into the pan along the
# scrape direction, then scrape across the pan bottom pressing with 5 N.
#
# Gripper conventions (gta_core/robot/description.py): gripper.z is the approach axis,
# gripper.y the finger axis. The paper's AxisAlign(gripper y, pan scrape_dir) fixes the roll
# about the tip axis; with this gripper's finger axis that roll is "fingers across the scrape
# direction" (pan.scrape_side = scrape_dir x surface_normal), which keeps the blade flat at
# 45 deg to the pan bottom instead of edge-on.
name: scraping
description: Grasp the spatula, align its tip at 45 deg in the pan, scrape with 5 N along the scrape direction.
objects:
  spatula:
    class: spatula
    role: tool
    reference: {frame: ../spatula/reference_0, keypoints: ../spatula/reference_0/keypoints.json}
    target: ../spatula/target_v1_c0
  pan:
    class: pan
    role: target
    reference: {frame: ../pan/reference_0, keypoints: ../pan/reference_0/keypoints.json}
    target: ../pan/target_v1_c0
axes:
  spatula.tip_dir: {from_keypoints: [neck, tip]}                          # unit(tip - neck)
  spatula.grasp_dir: {from_keypoints: [handle, neck], project_onto: world.up}   # handle direction, horizontal
  pan.surface_normal: {normal_at: center, radius: 0.03}                   # inner-bottom normal, up
  pan.surface_dir: {axis: surface_normal, negate: true}                   # into the pan bottom
  pan.scrape_dir: {from_keypoints: [handle, center], project_onto: surface_normal}
  pan.scrape_side: {cross: [scrape_dir, surface_normal]}
steps:
  - name: pregrasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: spatula.grasp_dir}                  # fingers (y) across the handle
      - PosAlign: {g1: gripper.tcp, g2: spatula.handle, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: grasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: spatula.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: spatula.handle}
    grasp: {object: spatula, at: handle}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 15}
  - name: lift
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - PosAlign: {g1: spatula.tip, g2: pan.center, theta: 0.15, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 2}, timeout: 20}
  - name: align
    controllers:
      - AxisAlign: {a1: spatula.tip_dir, a2: pan.surface_dir, theta: [0, 0, 45], ref: pan.scrape_dir}
      - AxisAlign: {a1: gripper.y, a2: pan.scrape_side}
      - PosAlign: {g1: spatula.tip, g2: pan.center, theta: 0.02, alpha: world.up}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 20}
  - name: press
    controllers:
      - ForceAlign: {a1: pan.surface_dir, theta: 5.0, at: spatula.tip}
      - AxisAlign: {a1: spatula.tip_dir, a2: pan.surface_dir, theta: [0, 0, 45], ref: pan.scrape_dir}
      - AxisAlign: {a1: gripper.y, a2: pan.scrape_side}
      - PosAlign: {g1: spatula.tip, g2: pan.center}             # lateral only (the push axis is the force's)
    contact: {tool_point: spatula.tip, surface_point: pan.center, surface_normal: pan.surface_normal,
              stiffness: 2000, damping: 30}
    termination: {force: {tolerance: 0.1}, converged: {position: 0.003, rotation: 2}, timeout: 15}
  - name: scrape
    controllers:
      - ForceAlign: {a1: pan.surface_dir, theta: 5.0, at: spatula.tip}
      - AxisAlign: {a1: spatula.tip_dir, a2: pan.surface_dir, theta: [0, 0, 45], ref: pan.scrape_dir}
      - AxisAlign: {a1: gripper.y, a2: pan.scrape_side}
      - PosWaypoint: {g1: spatula.tip, g2: pan.center, alpha: pan.scrape_dir, theta: [0.0, 0.03, 0.06], speed: 0.03}
    contact: {tool_point: spatula.tip, surface_point: pan.center, surface_normal: pan.surface_normal,
              stiffness: 2000, damping: 30}
    termination: {force: {tolerance: 0.15}, waypoints: true, timeout: 20}
  - name: retreat
    controllers:
      - AxisAlign: {a1: spatula.tip_dir, a2: pan.surface_dir, theta: [0, 0, 45], ref: pan.scrape_dir}
      - PosAlign: {g1: spatula.tip, g2: pan.center, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 15}

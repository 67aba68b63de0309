# Pouring: grasp the mug by its handle, carry it over the bowl with its rim facing +x, tilt it
# 65 deg about its pour axis (the rim tangent), put it down beside the bowl, then grasp the
# whisk and stir a circle in the bowl.
name: pouring
description: Grasp the mug, pour into the bowl about the rim's edge axis, then grasp the whisk and stir.
objects:
  mug:
    class: mug
    role: tool
    reference: {frame: ../mug/reference_0, keypoints: ../mug/reference_0/keypoints.json}
    target: ../mug/target_v1_c0
  bowl:
    class: bowl
    role: target
    reference: {frame: ../bowl/reference_0, keypoints: ../bowl/reference_0/keypoints.json}
    target: ../bowl/target_v1_c0
  whisk:
    class: whisk
    role: tool
    reference: {frame: ../whisk/reference_0, keypoints: ../whisk/reference_0/keypoints.json}
    target: ../whisk/target_v1_c0
# The mug stands upright on the table, so its up axis is the support's up (gravity). Its rim direction
# uses the two surface keypoints handle -> rim (the pour point is opposite the handle); the opening's
# centre and the inner bottom are often hidden or in the air, so no axis depends on them.
axes:
  mug.up: {global: [0, 0, 1]}
  mug.rim_dir: {from_keypoints: [handle, rim], project_onto: up}
  mug.pour_axis: {cross: [up, rim_dir]}                     # rim tangent at the pour point
  mug.grasp_dir: {from_keypoints: [rim, handle], project_onto: world.up}
  bowl.up: {normal_at: center, radius: 0.03}
  whisk.tip_dir: {from_keypoints: [neck, tip]}
  whisk.grasp_dir: {from_keypoints: [handle, neck], project_onto: world.up}
steps:
  - name: mug_pregrasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: mug.grasp_dir}          # fingers (y) across the handle loop
      - PosAlign: {g1: gripper.tcp, g2: mug.handle, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: mug_grasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: mug.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: mug.handle}
    grasp: {object: mug, at: handle}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 15}
  - name: carry
    controllers:
      - AxisAlign: {a1: mug.up, a2: world.up}
      - AxisAlign: {a1: mug.rim_dir, a2: world.x}
      - PosAlign: {g1: mug.rim, g2: bowl.center, theta: 0.12, alpha: world.up}
    termination: {converged: {position: 0.003, rotation: 1.5}, timeout: 20}
  - name: pour
    controllers:
      # tilt 65 deg about the pour axis: with the mug held at its handle (grounded within 1 cm), 75 deg puts
      # joint_5_b at its 123 deg limit
      - AxisAlign: {a1: mug.up, a2: world.up, theta: [0, 0, 65], ref: world.x}
      - AxisAlign: {a1: mug.pour_axis, a2: world.y}
      - PosAlign: {g1: mug.rim, g2: bowl.center, theta: 0.10, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: unpour
    controllers:
      - AxisAlign: {a1: mug.up, a2: world.up}
      - AxisAlign: {a1: mug.pour_axis, a2: world.y}
      - PosAlign: {g1: mug.rim, g2: bowl.center, theta: 0.12, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: mug_place
    controllers:
      - AxisAlign: {a1: mug.up, a2: world.up}
      # beside the bowl, 13 cm toward the robot: frame (up, world.x, up x world.x) offsets in metres;
      # the rim is about one mug height (~9 cm) above the mug's bottom
      - PosWaypoint: {g1: mug.rim, g2: bowl.center, alpha: world.up, ref: world.x,
                      theta: [[0.17, -0.13, 0.0], [0.095, -0.13, 0.0]]}
    release: true
    termination: {waypoints: true, converged: {rotation: 2}, timeout: 20}
  - name: whisk_pregrasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: whisk.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: whisk.handle, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: whisk_grasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: whisk.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: whisk.handle}
    grasp: {object: whisk, at: handle}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 15}
  - name: whisk_over_bowl
    controllers:
      - AxisAlign: {a1: whisk.tip_dir, a2: world.down, theta: [0, 0, 30], ref: world.x}   # 30 deg from vertical
      - PosAlign: {g1: whisk.tip, g2: bowl.center, theta: 0.06, alpha: bowl.up}
    termination: {converged: {position: 0.004, rotation: 2}, timeout: 20}
  - name: stir
    controllers:
      - AxisAlign: {a1: whisk.tip_dir, a2: world.down, theta: [0, 0, 30], ref: world.x}
      # a circle of radius 3 cm, 1.5 cm above the bowl bottom: offsets [along up, r cos t, r sin t]
      - PosWaypoint:
          g1: whisk.tip
          g2: bowl.center
          alpha: bowl.up
          ref: world.x
          theta: [[0.015, 0.03, 0.0], [0.015, 0.0212, 0.0212], [0.015, 0.0, 0.03], [0.015, -0.0212, 0.0212],
                  [0.015, -0.03, 0.0], [0.015, -0.0212, -0.0212], [0.015, 0.0, -0.03], [0.015, 0.0212, -0.0212],
                  [0.015, 0.03, 0.0]]
    termination: {waypoints: true, converged: {rotation: 2}, timeout: 30}

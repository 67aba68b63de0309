# Screwing: grasp the screw by its head, hold it upright above the hole, push it in with
# ForceAlign along the insertion axis while turning it 45 deg about that axis; release it,
# then grasp the screwdriver, align its shaft on the screw head and drive with force and rotation.
name: screwing
description: Insert the screw into the plate hole with force and rotation, then drive it with the screwdriver.
objects:
  screw:
    class: screw
    role: tool
    reference: {frame: ../screw/reference_0, keypoints: ../screw/reference_0/keypoints.json}
    target: ../screw/target_v1_c0
  plate_hole:
    class: plate_hole
    role: target
    reference: {frame: ../plate_hole/reference_0, keypoints: ../plate_hole/reference_0/keypoints.json}
    target: ../plate_hole/target_v1_c0
  screwdriver:
    class: screwdriver
    role: tool
    reference: {frame: ../screwdriver/reference_0, keypoints: ../screwdriver/reference_0/keypoints.json}
    target: ../screwdriver/target_v1_c0
axes:
  screw.screw_axis: {from_keypoints: [head, tip]}
  screw.grasp_dir: {from_keypoints: [head, tip], project_onto: world.up}
  plate_hole.hole_axis: {normal_at: hole, radius: 0.025}            # top-surface normal around the hole, up
  plate_hole.insert: {axis: hole_axis, negate: true}                # into the hole
  plate_hole.edge_dir: {from_keypoints: [hole, corner], project_onto: hole_axis}
  plate_hole.side: {cross: [hole_axis, edge_dir]}
  screwdriver.shaft_dir: {from_keypoints: [handle, tip]}
  screwdriver.grasp_dir: {from_keypoints: [handle, tip], project_onto: world.up}
steps:
  - name: screw_pregrasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: screw.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: screw.head, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: screw_grasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: screw.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: screw.head}
    grasp: {object: screw, at: head}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 15}
  - name: screw_align
    controllers:
      - AxisAlign: {a1: screw.screw_axis, a2: plate_hole.insert}
      - AxisAlign: {a1: gripper.y, a2: world.y}                  # fingers along world y (y is perpendicular to the screw axis)
      - PosAlign: {g1: screw.tip, g2: plate_hole.hole, theta: 0.03, alpha: plate_hole.hole_axis}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 20}
  - name: screw_insert
    controllers:
      - ForceAlign: {a1: plate_hole.insert, theta: 10.0, at: screw.tip, max_speed: 0.02}
      - AxisAlign: {a1: screw.screw_axis, a2: plate_hole.insert}
      - PosAlign: {g1: screw.tip, g2: plate_hole.hole}          # lateral only (the push axis is the force's)
      - AxisAlign: {a1: gripper.y, a2: world.y, theta: [0, 0, -45], ref: world.x}   # turn -45 deg about the insertion axis
    contact: {tool_point: screw.tip, surface_point: plate_hole.hole, surface_normal: plate_hole.hole_axis,
              stiffness: 3000, damping: 40}
    release: true
    termination: {force: {tolerance: 0.15}, converged: {position: 0.003, rotation: 2}, timeout: 20}
  - name: screw_retreat
    controllers:
      - AxisAlign: {a1: gripper.x, a2: plate_hole.insert}
      - PosAlign: {g1: gripper.tcp, g2: plate_hole.hole, theta: 0.15, alpha: plate_hole.hole_axis}
    termination: {converged: {position: 0.004, rotation: 2}, timeout: 15}
  - name: driver_pregrasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: screwdriver.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: screwdriver.handle, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 1.5}, timeout: 20}
  - name: driver_grasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: screwdriver.grasp_dir}
      - PosAlign: {g1: gripper.tcp, g2: screwdriver.handle}
    grasp: {object: screwdriver, at: handle}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 15}
  - name: driver_align
    controllers:
      - AxisAlign: {a1: screwdriver.shaft_dir, a2: plate_hole.insert}
      - AxisAlign: {a1: gripper.y, a2: world.y}                  # fingers along world y (y is perpendicular to the screw axis)
      - PosAlign: {g1: screwdriver.tip, g2: screw.head, theta: 0.03, alpha: plate_hole.hole_axis}
    termination: {converged: {position: 0.003, rotation: 1}, timeout: 20}
  - name: drive
    controllers:
      - ForceAlign: {a1: plate_hole.insert, theta: 8.0, at: screwdriver.tip}
      - AxisAlign: {a1: screwdriver.shaft_dir, a2: plate_hole.insert}
      - PosAlign: {g1: screwdriver.tip, g2: screw.head}
      - AxisAlign: {a1: gripper.y, a2: world.y, theta: [0, 0, -45], ref: world.x}   # turn -45 deg about the insertion axis
    contact: {tool_point: screwdriver.tip, surface_point: screw.head, surface_normal: plate_hole.hole_axis,
              stiffness: 3000, damping: 40}
    termination: {force: {tolerance: 0.15}, converged: {position: 0.003, rotation: 1.5}, timeout: 20}

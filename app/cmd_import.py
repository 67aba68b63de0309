"""`gta import`: one frame of a ROS 1 / ROS 2 bag or a RealSense recording -> a frame directory.

Usage::

    gta import recording.bag --out frames/pan            # ROS 1 or RealSense .bag, first frame
    gta import my_ros2_bag/ --out frames/pan --time 2.5  # ROS 2 bag folder, 2.5 s after the bag starts
    gta import rec.bag --out F --index 10 --color-topic /camera/color/image_raw

``--time`` is in seconds from the start of the bag (its first message), like ``rosbag info`` shows;
``--index`` counts the colour topic's messages from 0. Depth and camera info are the messages nearest to
the chosen colour image. Writes ``color.png``, ``depth.png`` (uint16, with ``depth_scale``) and
``camera.json`` (K from CameraInfo; ``T_world_camera`` from TF when the bag has it). ``--list`` prints the
colour frames instead.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS 1 / RealSense .bag file, or ROS 2 bag folder (or its .db3 / .mcap file)")
    p.add_argument("--out", help="frame directory to write")
    p.add_argument("--color-topic", help="sensor_msgs/Image or CompressedImage topic (default: picked)")
    p.add_argument("--depth-topic", help="depth Image aligned to colour, 16UC1 mm or 32FC1 m (default: picked)")
    p.add_argument("--info-topic", help="colour CameraInfo topic (default: picked)")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--time", type=float, help="seconds from the start of the bag (nearest colour frame)")
    when.add_argument("--index", type=int, help="colour frame index, from 0 (default 0)")
    p.add_argument("--list", action="store_true", help="list the colour frames (index, seconds) and exit")


def run(args: argparse.Namespace) -> int:
    from gta_core.errors import GTAError
    from gta_core.recordings import list_frames, read_frame, write_frame

    if args.list:
        frames = list_frames(args.bag, color_topic=args.color_topic)
        for f in frames:
            print(f"{f.index}\t{f.t:.3f} s")
        print(f"{len(frames)} colour frames")
        return 0
    if not args.out:
        raise GTAError("gta import: --out DIR is required (or --list)")
    imported = read_frame(
        args.bag,
        index=args.index,
        time=args.time,
        color_topic=args.color_topic,
        depth_topic=args.depth_topic,
        info_topic=args.info_topic,
    )
    out = write_frame(imported, Path(args.out))
    t = imported.topics
    cam = imported.frame.camera
    print(f"frame {imported.index} of {args.bag}: colour {t.color}, depth {t.depth or '(none)'}, info {t.info}")
    pose = f"pose from TF ({imported.world_frame} -> camera)" if imported.has_pose else "no TF: pose left out"
    print(f"{cam.width}x{cam.height}, fx {cam.fx:.1f}, depth_scale {imported.depth_scale:g} m; {pose}")
    for w in imported.warnings:
        print(f"warning: {w}")
    print(f"wrote {out}")
    return 0

"""`gta capture`: one RGB-D frame from a connected RealSense -> a frame directory.

Usage::

    gta capture --out frames/live              # 640x480 @ 30 fps, depth aligned to colour
    gta capture --out F --width 848 --height 480 --serial 123456789

Needs the optional ``realsense`` extra (``pip install -e '.[realsense]'``). Without it, or without a
camera, it prints one ``error:`` line and exits 2.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="frame directory to write")
    p.add_argument("--width", type=int, default=640, help="stream width in pixels (default 640)")
    p.add_argument("--height", type=int, default=480, help="stream height in pixels (default 480)")
    p.add_argument("--fps", type=int, default=30, help="frames per second (default 30)")
    p.add_argument("--warmup", type=int, default=15, help="frames dropped while exposure settles (default 15)")
    p.add_argument("--serial", help="camera serial number, when several are connected")


def run(args: argparse.Namespace) -> int:
    from gta_core.capture import CaptureConfig, capture_frame
    from gta_core.scene import save_frame

    cfg = CaptureConfig(args.width, args.height, args.fps, args.warmup, serial=args.serial)
    frame = capture_frame(cfg)
    out = save_frame(frame, args.out)
    cam = frame.camera
    print(f"captured {cam.width}x{cam.height}, fx {cam.fx:.1f}, depth_scale {cam.depth_scale:g} m; wrote {out}")
    return 0

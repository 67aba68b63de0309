"""`gta bench`: performance figures, each measured side by side with the naive way in the same run.

Every figure is a :class:`Figure` ``{"name", "value", "unit", "baseline", "notes"}``. Ratios are
computed from timings taken *interleaved* in one process (exact, naive, exact, naive, ...; the
median of each), so they hold on a noisy machine even where absolute times do not.

Methods:

- **Time**: ``time.perf_counter`` around one call; the figure is the median over the repeats.
- **Peak memory**: ``tracemalloc`` (numpy registers its array buffers with it), the peak of one
  call above the memory held before it, with the inputs already built. Both sides of a memory
  ratio are numpy code measured the same way.
- **Heatmap** (issue 4's exact full-resolution cosine map): a random (C, 60, 80) float32 grid
  covering a 640x480 image and one unit descriptor. *Naive* is the DIFT demo's way written in
  numpy float32: bilinearly upsample the grid to (C, 480, 640) (``align_corners=False``, the
  same sampling as ``F.interpolate``), then take the cosine at every pixel. *Exact* is
  :func:`gta_core.correspondence.cosine_heatmap`. "cold" includes the per-target preparation
  (Gram terms and the norm map, once per target image); "warm" is a further click on the same
  target. The headline ``heatmap_speedup`` and ``heatmap_memory_ratio`` compare a click (warm)
  against the naive click, which must build the upsampled features (or hold them: its peak is
  at least their size either way); the ``_cold`` figures include the preparation.
"""

from __future__ import annotations

import gc
import math
import platform
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.features.base import FeatureMap


@dataclass
class Figure:
    """One benchmark figure.

    Attributes:
        name: e.g. ``heatmap_speedup``; variants carry a suffix (``heatmap_speedup_c1536``).
        value: the number.
        unit: ``x`` for ratios, ``ms``, ``MiB``, ``abs`` (a plain absolute number).
        baseline: what it is measured against (for ratios) or the baseline's own value.
        notes: how it was measured.
    """

    name: str
    value: float
    unit: str
    baseline: str
    notes: str

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["value"] = float(d["value"]) if math.isfinite(float(d["value"])) else None
        return d


def machine() -> str:
    """A one-line description of the machine (CPU, cores, torch threads)."""
    import os

    try:
        import torch

        threads = f", torch {torch.__version__} with {torch.get_num_threads()} threads"
    except ImportError:  # pragma: no cover
        threads = ""
    cpu = platform.processor() or platform.machine()
    mem = ""
    try:  # Linux: the CPU model and the memory size
        info = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
        model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")), "")
        cpu = f"{model} ({platform.machine()})" if model else cpu
        kb = next(ln.split()[1] for ln in Path("/proc/meminfo").read_text().splitlines() if ln.startswith("MemTotal"))
        mem = f", {int(kb) / 1024**2:.0f} GiB RAM"
    except (OSError, StopIteration, ValueError, IndexError):
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, {platform.system()} (CPU only, no GPU used){threads}"


# --------------------------------------------------------------------------- measuring


def _median_ms(times: list[float]) -> float:
    return float(np.median(times) * 1e3)


def interleaved(fns: dict[str, Callable[[], Any]], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median milliseconds of each function, called in turn ``repeats`` times (after ``warmup`` rounds)."""
    for _ in range(warmup):
        for f in fns.values():
            f()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: _median_ms(v) for k, v in times.items()}


def peak_bytes(fn: Callable[[], Any]) -> tuple[int, Any]:
    """Peak bytes allocated by one call of ``fn`` above what was held before it (``tracemalloc``)."""
    gc.collect()
    was = tracemalloc.is_tracing()
    if not was:
        tracemalloc.start()
    tracemalloc.reset_peak()
    before = tracemalloc.get_traced_memory()[0]
    out = fn()
    peak = tracemalloc.get_traced_memory()[1] - before
    if not was:
        tracemalloc.stop()
    return max(int(peak), 1), out


# --------------------------------------------------------------------------- heatmaps


def random_feature_map(
    channels: int, grid: tuple[int, int] = (60, 80), image: tuple[int, int] = (480, 640), seed: int = 0
):
    """A (C, Hg, Wg) float32 random feature map covering an (H, W) image."""
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((channels, *grid), dtype=np.float32)
    return FeatureMap.covering(g, image, "bench")


def naive_heatmap(fm: FeatureMap, desc: np.ndarray) -> np.ndarray:
    """The naive way, float32: upsample the grid to (C, H, W) bilinearly, then the cosine at every pixel.

    Returns (N, H, W) float32. Memory: the (C, H, W) upsampled features plus (H, W) maps.
    """
    h, w = fm.image_size
    hg, wg = fm.grid_size
    gx = np.clip((np.arange(w) - fm.offset[0]) / fm.scale[0], 0, wg - 1)
    gy = np.clip((np.arange(h) - fm.offset[1]) / fm.scale[1], 0, hg - 1)
    x0 = np.minimum(np.floor(gx).astype(int), max(wg - 2, 0))
    y0 = np.minimum(np.floor(gy).astype(int), max(hg - 2, 0))
    tx = (gx - x0).astype(np.float32)
    ty = (gy - y0).astype(np.float32)[:, None]
    x1, y1 = np.minimum(x0 + 1, wg - 1), np.minimum(y0 + 1, hg - 1)
    g = fm.grid
    up = np.empty((fm.channels, h, w), np.float32)
    for c0 in range(0, fm.channels, 32):  # channel blocks: temporaries stay small next to `up`
        blk = g[c0 : c0 + 32]
        rows = blk[:, :, x0] * (1 - tx) + blk[:, :, x1] * tx
        up[c0 : c0 + 32] = rows[:, y0] * (1 - ty) + rows[:, y1] * ty
    flat = up.reshape(fm.channels, -1)
    norms = np.sqrt(np.einsum("cp,cp->p", flat, flat))
    d = np.asarray(desc, np.float32).reshape(-1, fm.channels)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    dots = d @ flat
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(norms > 0, dots / norms, 0.0).astype(np.float32)
    return np.clip(out, -1, 1).reshape(len(d), h, w)


def torch_naive_heatmap(fm: FeatureMap, desc: np.ndarray) -> np.ndarray:
    """DIFT's demo verbatim in torch: ``F.interpolate`` to image size, then ``F.cosine_similarity``."""
    import torch
    import torch.nn.functional as F

    with torch.no_grad():
        g = torch.from_numpy(fm.grid)[None]
        up = F.interpolate(g, size=fm.image_size, mode="bilinear", align_corners=False)
        d = torch.from_numpy(np.asarray(desc, np.float32).reshape(-1, fm.channels))
        out = F.cosine_similarity(d[:, :, None, None], up, dim=1)
    return out.numpy()


def bench_heatmap(
    channels: int, grid: tuple[int, int], image: tuple[int, int], repeats: int, suffix: str = ""
) -> list[Figure]:
    """Exact vs naive heatmaps at ``channels``: speed (warm and cold), peak memory, largest difference."""
    from gta_core.correspondence import clear_cache, cosine_heatmap

    fm = random_feature_map(channels, grid, image)
    rng = np.random.default_rng(1)
    desc = rng.standard_normal((1, channels)).astype(np.float32)
    size = f"{channels} channels, {grid[0]}x{grid[1]} grid -> {image[1]}x{image[0]}"

    def cold() -> np.ndarray:
        clear_cache()
        return cosine_heatmap(fm, desc)

    cosine_heatmap(fm, desc)
    t = interleaved(
        {
            "warm": lambda: cosine_heatmap(fm, desc),
            "cold": cold,
            "naive": lambda: naive_heatmap(fm, desc),
            "torch": lambda: torch_naive_heatmap(fm, desc),
        },
        repeats,
        warmup=0,
    )
    exact = cosine_heatmap(fm, desc)
    naive = naive_heatmap(fm, desc)
    # The difference is taken against a float64 naive map (the float32 naive has its own rounding).
    ref64 = _naive64(fm, desc)
    diff = float(np.abs(exact.astype(np.float64) - ref64).max())
    diff32 = float(np.abs(exact - naive).max())
    clear_cache()
    m_cold, _ = peak_bytes(lambda: cosine_heatmap(fm, desc))
    m_warm, _ = peak_bytes(lambda: cosine_heatmap(fm, desc))
    m_naive, _ = peak_bytes(lambda: naive_heatmap(fm, desc))
    mib = 1024 * 1024
    return [
        Figure(
            f"heatmap_speedup{suffix}",
            t["naive"] / t["warm"],
            "x",
            f"naive upsample-then-cosine {t['naive']:.1f} ms",
            f"{size}; exact click on a prepared target {t['warm']:.2f} ms; median of {repeats}, interleaved",
        ),
        Figure(
            f"heatmap_speedup_cold{suffix}",
            t["naive"] / t["cold"],
            "x",
            f"naive upsample-then-cosine {t['naive']:.1f} ms",
            f"{size}; exact incl. the per-target preparation (Gram terms, norm map) {t['cold']:.2f} ms",
        ),
        Figure(
            f"heatmap_speedup_vs_torch{suffix}",
            t["torch"] / t["warm"],
            "x",
            f"torch F.interpolate + F.cosine_similarity {t['torch']:.1f} ms",
            f"{size}; the DIFT demo's two calls in torch (its own threads) against the exact warm click",
        ),
        Figure(
            f"heatmap_memory_ratio{suffix}",
            m_naive / m_warm,
            "x",
            f"naive peak {m_naive / mib:.1f} MiB",
            f"{size}; exact click peak {m_warm / mib:.2f} MiB (tracemalloc)",
        ),
        Figure(
            f"heatmap_memory_ratio_cold{suffix}",
            m_naive / m_cold,
            "x",
            f"naive peak {m_naive / mib:.1f} MiB",
            f"{size}; exact incl. preparation peak {m_cold / mib:.2f} MiB (tracemalloc)",
        ),
        Figure(
            f"heatmap_max_abs_diff{suffix}",
            diff,
            "abs",
            "float64 naive upsample-then-cosine",
            f"{size}; largest |exact - naive| over all pixels (float32 naive: {diff32:.2e})",
        ),
    ]


def _naive64(fm: FeatureMap, desc: np.ndarray) -> np.ndarray:
    """The naive map in float64, channel block by block (a precise reference for the difference)."""
    h, w = fm.image_size
    f64 = FeatureMap(fm.grid.astype(np.float64), fm.image_size, fm.scale, fm.offset, fm.backbone)
    d = np.asarray(desc, np.float64).reshape(-1, fm.channels)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    dots = np.zeros((len(d), h * w))
    n2 = np.zeros(h * w)
    v, u = np.mgrid[0:h, 0:w]
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    g = f64.pixel_to_grid(uv)
    hg, wg = fm.grid_size
    x0 = np.floor(g[:, 0]).astype(int)
    y0 = np.floor(g[:, 1]).astype(int)
    x1, y1 = np.minimum(x0 + 1, wg - 1), np.minimum(y0 + 1, hg - 1)
    fx, fy = g[:, 0] - x0, g[:, 1] - y0
    for c0 in range(0, fm.channels, 64):
        G = f64.grid[c0 : c0 + 64]
        f = (
            G[:, y0, x0] * (1 - fx) * (1 - fy)
            + G[:, y0, x1] * fx * (1 - fy)
            + G[:, y1, x0] * (1 - fx) * fy
            + G[:, y1, x1] * fx * fy
        )
        dots += d[:, c0 : c0 + 64] @ f
        n2 += np.einsum("cp,cp->p", f, f)
    n = np.sqrt(n2)
    return np.clip(np.where(n > 0, dots / np.maximum(n, 1e-300), 0.0), -1, 1).reshape(len(d), h, w)


def bench_many_keypoints(
    channels: int, grid: tuple[int, int], image: tuple[int, int], repeats: int, k: int = 8
) -> list[Figure]:
    """``k`` keypoints in one call against ``k`` single calls (same prepared target)."""
    from gta_core.correspondence import cosine_heatmap

    fm = random_feature_map(channels, grid, image)
    desc = np.random.default_rng(2).standard_normal((k, channels)).astype(np.float32)
    cosine_heatmap(fm, desc[:1])

    def singles() -> None:
        for i in range(k):
            cosine_heatmap(fm, desc[i : i + 1])

    t = interleaved({"batch": lambda: cosine_heatmap(fm, desc), "single": singles}, repeats)
    return [
        Figure(
            f"heatmap_batch{k}_speedup",
            t["single"] / t["batch"],
            "x",
            f"{k} single calls {t['single']:.1f} ms",
            f"{k} keypoints in one call {t['batch']:.1f} ms; {channels} channels, {grid[0]}x{grid[1]} grid -> "
            f"{image[1]}x{image[0]}, prepared target",
        ),
    ]


# --------------------------------------------------------------------------- QP cascade


def scraping_align_levels(robot: Any, q: np.ndarray) -> list[Any]:
    """The scraping align step's 3 task levels at ``q`` (the spatula held in the gripper, the pan on the table):

    priority 0: PosAlign(spatula.tip -> pan.center + 3 cm up) (3 rows);
    priority 1: AxisAlign(spatula.tip_dir -> pan.into tilted 45 deg toward pan.scrape_dir) (2 rows);
    priority 2: AxisAlign(spatula.blade_normal -> pan.surface_normal) (2 rows).
    """
    from gta_core.robot.qp import task_levels
    from gta_core.skills.base import WorldState
    from gta_core.skills.controllers import AxisAlign, PosAlign

    T = robot.fk(q)
    R, p = T[:3, :3], T[:3, 3]
    tip = p + R @ np.array([0.0, 0.0, 0.20])
    state = WorldState(
        T,
        points={"spatula.tip": tip, "pan.center": np.array([0.45, -0.06, 0.02])},
        axes={
            "spatula.tip_dir": R[:, 2],
            "spatula.blade_normal": R[:, 0],
            "pan.into": np.array([0.0, 0.0, -1.0]),
            "pan.surface_normal": np.array([0.0, 0.0, 1.0]),
            "pan.scrape_dir": np.array([1.0, 0.0, 0.0]),
        },
    )
    ctrls = [
        PosAlign("spatula.tip", "pan.center", theta=0.03, alpha="pan.surface_normal"),
        AxisAlign("spatula.tip_dir", "pan.into", theta=[0, 0, 45], ref="pan.scrape_dir"),
        AxisAlign("spatula.blade_normal", "pan.surface_normal"),
    ]
    rows = [c.rows(state, 0.01) for c in ctrls]
    return task_levels([(r.A, r.b) for r in rows], robot.jacobian(q))


def loaded_description(folder: Path) -> Any:
    """The bundled GP4 loaded through the ``--urdf`` path: written to ``folder`` with its TCP and tool0 links
    renamed (``bench_tcp``, ``bench_tool0``) and loaded with ``tcp_link="bench_tcp"`` (same kinematics)."""
    from gta_core.io import atomic_write_text
    from gta_core.robot.chain import rename_links
    from gta_core.robot.description import generate_urdf
    from gta_core.robot.model import load_robot_spec
    from gta_core.robot.source import RobotSpec

    path = Path(folder) / "bench_cell.urdf"
    atomic_write_text(path, rename_links(generate_urdf(), {"tcp": "bench_tcp", "tool0": "bench_tool0"}))
    return load_robot_spec(RobotSpec(urdf=path, tcp_link="bench_tcp"), dof=6)


def bench_qp(repeats: int) -> list[Figure]:
    """One control step of the 3-level strict cascade (plus the posture level) per solver, and weighted mode;
    the DAQP strict step again on the description loaded from a file (:func:`loaded_description`)."""
    import tempfile

    from gta_core.robot.model import load_robot
    from gta_core.robot.qp import QPConfig, installed_solvers, joint_velocity_bounds, posture_level, solve_levels

    robot = load_robot()
    with tempfile.TemporaryDirectory() as d:
        loaded = loaded_description(Path(d))
    rng = np.random.default_rng(0)
    qs = [robot.random_q(rng, margin=0.3) for _ in range(8)]

    def prepare(rb: Any, cfg: QPConfig) -> list[Any]:
        return [
            (
                scraping_align_levels(rb, q) + [posture_level(q, rb.q_home, cfg)],
                *joint_velocity_bounds(q, rb.q_min, rb.q_max, rb.v_max, 0.01, cfg),
            )
            for q in qs
        ]

    def stepper(cfg: QPConfig, prepared: list[Any]) -> Callable[[], None]:
        def step() -> None:
            for lv, lb, ub in prepared:
                solve_levels(lv, lb, ub, cfg)

        return step

    solvers = installed_solvers()
    fns: dict[str, Callable[[], Any]] = {}
    for s in solvers:
        for mode in ("strict", "weighted"):
            cfg = QPConfig(solver=s, mode=mode)
            fns[f"{s}/{mode}"] = stepper(cfg, prepare(robot, cfg))
    if "daqp" in solvers:
        cfg = QPConfig(solver="daqp", mode="strict")
        fns["loaded"] = stepper(cfg, prepare(loaded, cfg))
    t = {k: v / len(qs) for k, v in interleaved(fns, repeats).items()}
    base = t.get("daqp/strict")
    out = []
    note = (
        "3 task levels (PosAlign 3 rows, AxisAlign 2, AxisAlign 2) + posture on the GP4 at 8 random "
        "configurations; the SVD null spaces and every QP of the cascade (rows, Jacobian and bounds built "
        "beforehand); median of "
        f"{repeats} x 8 steps"
    )
    if base is not None:
        out.append(Figure("qp_strict_step_ms", base, "ms", "goal 0.2 ms (DAQP)", note))
    for k, v in t.items():
        if k in ("daqp/strict", "loaded"):
            continue
        s, mode = k.split("/")
        name = f"qp_{mode}_step_ms_{s}" if s != "daqp" else f"qp_{mode}_step_ms"
        rel = f"{v / base:.1f}x the DAQP strict step" if base else ""
        out.append(Figure(name, v, "ms", f"qp_strict_step_ms {base:.3f} ms" if base else "", f"{rel}; {note}"))
    if base is not None and "loaded" in t:
        v = t["loaded"]
        out.append(
            Figure(
                "qp_strict_step_ms_loaded",
                v,
                "ms",
                f"qp_strict_step_ms {base:.3f} ms",
                f"{v / base:.2f}x the bundled description's step; the same GP4 loaded through --urdf "
                f"(links renamed, --tcp-link bench_tcp); {note}",
            )
        )
    return out


# --------------------------------------------------------------------------- rollouts and features


def bench_rollouts(task_dir: Path, quick: bool) -> list[Figure]:
    """The full rollout time of each sample task (grounding with ``geometry`` not included)."""
    out: list[Figure] = []
    tasks = sorted(task_dir.glob("*.yaml")) if task_dir.is_dir() else []
    if not tasks:
        return [Figure("rollout_ms", float("nan"), "ms", "", f"no sample tasks in {task_dir}; skipped")]
    try:
        from gta_core.skills.tasks import ground_task
    except ImportError as e:
        return [Figure("rollout_ms", float("nan"), "ms", "", f"skills layer not available ({e}); skipped")]
    run = _rollout_fn()
    for path in tasks[:1] if quick else tasks:
        try:
            gt = ground_task(path, backbone="geometry", progress=False)
            t0 = time.perf_counter()
            traj = run(gt)
            ms = (time.perf_counter() - t0) * 1e3
            tt = np.asarray(getattr(traj, "t", []), dtype=float).reshape(-1)
            n = len(tt)
            sim = float(tt[-1]) if n else float("nan")
            ok = getattr(traj, "success", None)
            out.append(
                Figure(
                    f"rollout_ms_{path.stem}",
                    ms,
                    "ms",
                    f"{sim:.1f} s simulated" if n else "",
                    f"{n} control steps; success={ok}; grounding (geometry) not included",
                )
            )
        except Exception as e:  # noqa: BLE001 - a figure that cannot be measured is reported, not fatal
            out.append(Figure(f"rollout_ms_{path.stem}", float("nan"), "ms", "", f"failed: {type(e).__name__}: {e}"))
    return out


def _rollout_fn() -> Callable[[Any], Any]:
    """How a grounded task is rolled out (the robot layer's entry point)."""
    from gta_core.robot import rollout as ro

    for name in ("rollout_task", "rollout_grounded", "run_task"):
        fn = getattr(ro, name, None)
        if callable(fn):
            return fn
    to_steps = None
    for mod_name in ("gta_core.skills.grounded", "gta_core.robot.rollout"):
        import importlib

        mod = importlib.import_module(mod_name)
        to_steps = getattr(mod, "rollout_inputs", None) or to_steps

    def run(gt: Any) -> Any:
        if hasattr(gt, "rollout"):
            return gt.rollout()
        if to_steps is None:
            raise RuntimeError("no rollout entry point for a grounded task in gta_core.robot.rollout")
        steps, objects = to_steps(gt)
        return ro.rollout(steps, objects)

    return run


def bench_frame(seed: int = 0) -> Any:
    """A 640x480 RGB-D frame: a shipped synthetic spatula target (sample_data), else a plain box on a table."""
    from gta_core.errors import FrameError
    from gta_core.scene import Camera, Frame, load_frame

    sample = Path(__file__).resolve().parents[1] / "sample_data"
    for d in sorted(sample.glob("spatula/target_*")):
        try:
            f = load_frame(d)
        except FrameError:
            continue
        if f.has_depth and (f.height, f.width) == (480, 640):
            return f
    h, w = 480, 640
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    T[:3, 3] = [0.4, 0.18, 0.45]
    K = np.array([[426.6, 0, 319.5], [0, 426.6, 239.5], [0, 0, 1]])
    cam = Camera(w, h, K, 0.0001, T)
    color = np.full((h, w, 3), 170, np.uint8)
    depth = np.full((h, w), 0.45, np.float32)
    color[200:280, 150:490] = (90, 60, 40)
    depth[200:280, 150:490] = 0.43
    rng = np.random.default_rng(seed)
    depth += rng.normal(0, 0.0005, depth.shape).astype(np.float32)
    return Frame(color, cam, depth, name="bench")


def real_frame() -> tuple[Any, str]:
    """A real cluttered 640x480 RGB-D frame when ../shared/realdata is beside the checkout, else bench_frame()."""
    from gta_core.errors import FrameError
    from gta_core.scene import load_frame

    d = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "uoc_0"
    try:
        return load_frame(d), "real frame uoc_0"
    except FrameError:
        return bench_frame(), "synthetic frame (no real frames beside the checkout)"


def bench_features(quick: bool, repeats: int) -> list[Figure]:
    """``geometry`` extraction per 640x480 frame; DINOv2 ViT-B (random weights) at 448 px against it."""
    from gta_core.errors import GTAError
    from gta_core.features import get_backbone

    frame = bench_frame()
    out: list[Figure] = []
    try:
        geo = get_backbone("geometry")
    except GTAError as e:
        return [Figure("geometry_extract_ms", float("nan"), "ms", "", f"geometry backbone unavailable: {e}")]

    def geometry() -> Any:
        getattr(geo, "_cache", {}).clear()  # the backbone memoises its per-frame analysis: time a fresh one
        return geo.extract(frame)

    fns: dict[str, Callable[[], Any]] = {"geometry": geometry}
    real, real_name = real_frame()
    hybrid = get_backbone("geometry-sift")

    def parse_and_features() -> Any:
        from gta_core.correspondence.objects import focused
        from gta_core.parsing import clear_parse_cache, parse_scene

        clear_parse_cache()
        getattr(hybrid, "_cache", {}).clear()
        parse = parse_scene(real)
        if not parse.objects:
            return hybrid.extract(real)
        return hybrid.extract(focused(real, parse, 0))

    fns["parse"] = parse_and_features
    from gta_core.parsing import parse_scene

    real_name += f", {len(parse_scene(real).objects)} objects parsed"
    if not quick:
        try:
            from gta_core.features.dinov2 import DINOv2Backbone, random_model

            dino = DINOv2Backbone(module=random_model("base"), size=448)
            fns["dinov2"] = lambda: dino.extract(frame)
        except Exception as e:  # noqa: BLE001
            out.append(Figure("dinov2_vitb_448_forward_ms", float("nan"), "ms", "", f"unavailable: {e}"))
    t = interleaved(fns, repeats)
    out.insert(
        0, Figure("geometry_extract_ms", t["geometry"], "ms", "", f"one 640x480 RGB-D frame, median of {repeats}")
    )
    out.append(
        Figure(
            "parse_features_ms",
            t["parse"],
            "ms",
            f"geometry {t['geometry']:.1f} ms",
            f"{t['parse'] / t['geometry']:.1f}x the geometry backbone: scene parsing (plane, objects) plus "
            f"geometry-sift features of its largest object, one 640x480 RGB-D frame ({real_name}), median of "
            f"{repeats}; the target is 300 ms on a 2-core CPU",
        )
    )
    if "dinov2" in t:
        out.append(
            Figure(
                "dinov2_vitb_448_forward_ms",
                t["dinov2"],
                "ms",
                f"geometry {t['geometry']:.1f} ms",
                f"{t['dinov2'] / t['geometry']:.1f}x the geometry backbone; DINOv2 ViT-B/14, random weights, "
                f"448 px long side (CPU), the same 640x480 frame, median of {repeats}",
            )
        )
    return out


# --------------------------------------------------------------------------- the run


SECTIONS = ("heatmap", "keypoints", "qp", "rollout", "features")


def run_bench(
    quick: bool = False,
    sections: tuple[str, ...] = SECTIONS,
    log: Callable[[str], None] = print,
    task_dir: Path | None = None,
) -> list[Figure]:
    """All figures. ``quick``: tiny sizes and few repeats (the CI smoke run; not for the README)."""
    figs: list[Figure] = []
    if quick:
        grid, image, chans, rep = (6, 8), (48, 64), [(16, "")], 3
    else:
        grid, image, chans, rep = (60, 80), (480, 640), [(768, ""), (1536, "_c1536")], 3
    if "heatmap" in sections:
        for c, suffix in chans:
            log(f"bench: heatmap, {c} channels")
            figs += bench_heatmap(c, grid, image, rep, suffix)
    if "keypoints" in sections:
        log("bench: 8 keypoints per call")
        figs += bench_many_keypoints(chans[0][0], grid, image, rep)
    if "qp" in sections:
        log("bench: QP cascade")
        figs += bench_qp(5 if quick else 100)
    if "rollout" in sections:
        log("bench: rollouts")
        root = Path(__file__).resolve().parents[1] / "sample_data" / "tasks"
        figs += bench_rollouts(task_dir or root, quick)
    if "features" in sections:
        log("bench: feature extraction")
        figs += bench_features(quick, 2 if quick else 5)
    return figs


def format_table(figs: list[Figure]) -> str:
    """A Markdown table of the figures."""
    lines = ["| figure | value | unit | baseline | notes |", "|---|---|---|---|---|"]
    for f in figs:
        v = f.value
        if not math.isfinite(v):
            s = "n/a"
        elif f.unit == "abs":
            s = f"{v:.1e}"
        elif abs(v) >= 100:
            s = f"{v:.0f}"
        elif abs(v) >= 1:
            s = f"{v:.1f}"
        else:
            s = f"{v:.3f}"
        lines.append(f"| `{f.name}` | {s} | {f.unit} | {f.baseline} | {f.notes} |")
    return "\n".join(lines)


__all__ = [
    "SECTIONS",
    "Figure",
    "bench_features",
    "bench_heatmap",
    "bench_many_keypoints",
    "bench_qp",
    "bench_rollouts",
    "format_table",
    "interleaved",
    "machine",
    "naive_heatmap",
    "peak_bytes",
    "run_bench",
    "scraping_align_levels",
    "torch_naive_heatmap",
]

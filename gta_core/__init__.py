"""GTA Studio core library: Grounded Task Axes, from RGB-D frames to robot motion.

The pipeline, one module per stage:

``scene`` (frames, cameras) -> ``features`` (backbones) -> ``correspondence``
(matched pixels) -> ``grounding`` (3D keypoints and axes) -> ``skills`` (lifted and
grounded skills) -> ``robot`` (GP4 model, QP cascade, rollout).
``synth`` makes synthetic scenes with ground truth; ``evaluation`` reruns the
paper's protocol.
"""

from gta_core.errors import GTAError

__version__ = "0.1.0"
__all__ = ["GTAError", "__version__"]

"""The MuJoCo side: the leg as MJCF (``to_mjcf``), per-leg MJX models with their derived constants
(``leg_model``), and the MJX plant. ``jaxleg.mjx_base_model`` gives a loop's template."""

from jaxleg._mjcf import JOINT_NAMES as JOINT_NAMES
from jaxleg._mjcf import to_mjcf as to_mjcf
from jaxleg._mjx_plant import leg_model as leg_model
from jaxleg._mjx_plant import mjx_plant as mjx_plant

__all__ = [
    "JOINT_NAMES",
    "leg_model",
    "mjx_plant",
    "to_mjcf",
]

"""Scenarios (what the sensors and the plant add: noise, friction, bias, spreads) and presets (the
paper's choices), by name."""

from jaxleg._scenarios import PRESETS as PRESETS
from jaxleg._scenarios import Preset as Preset
from jaxleg._scenarios import SCENARIOS as SCENARIOS
from jaxleg._scenarios import Scenario as Scenario
from jaxleg._scenarios import preset as preset
from jaxleg._scenarios import scenario as scenario

__all__ = [
    "Preset",
    "preset",
    "PRESETS",
    "Scenario",
    "scenario",
    "SCENARIOS",
]

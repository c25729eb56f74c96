"""Plant emulator: four screw-jack actuator channels (SPEC §1) as a pure model and as a CAN node."""

from plant_py.errors import PlantError
from plant_py.model import ChannelParams, ChannelState, Plant

__all__ = ["ChannelParams", "ChannelState", "Plant", "PlantError"]

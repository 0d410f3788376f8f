"""vehicle_bridge: the scale car's CAN protocol, safety gate, bus access and ECU emulator.

Pure cores (``BridgeCore``, ``EcuCore``, ``SafetyGate``, ``EcuSafety``) take ``now_ns`` and
return frames; the runners put them on a python-can bus. Must not import icoil.
"""

from .bridge import BridgeConfig, BridgeCore, VehicleState
from .bus import BusConfig, CanPort, open_bus
from .codec import CanCodec, CanFrame, DecodedFrame, crc8_j1850, frame_checksum
from .ecu import EcuConfig, EcuCore, EcuRunner
from .ecu_safety import Actuation, EcuSafety, EcuSafetyConfig, EcuState
from .errors import (BusError, BusOpenError, ConfigError, DbcError, EncodeError,
                     VehicleBridgeError)
from .plant import KinematicPlant, Plant, PlantState, PowertrainConfig
from .runner import BridgeRunner, CoreRunner
from .rx import RxConfig, RxMonitor
from .safety import DriveCommand, DriveOutput, GateConfig, GateState, SafetyGate, StopReason

__all__ = [
    "Actuation", "BridgeConfig", "BridgeCore", "BridgeRunner", "BusConfig", "BusError",
    "BusOpenError", "CanCodec", "CanFrame", "CanPort", "ConfigError", "CoreRunner", "DbcError",
    "DecodedFrame", "DriveCommand", "DriveOutput", "EcuConfig", "EcuCore", "EcuRunner",
    "EcuSafety", "EcuSafetyConfig", "EcuState", "EncodeError", "GateConfig", "GateState",
    "KinematicPlant", "Plant", "PlantState", "PowertrainConfig", "RxConfig", "RxMonitor",
    "SafetyGate", "StopReason", "VehicleBridgeError", "VehicleState", "crc8_j1850",
    "frame_checksum", "open_bus",
]

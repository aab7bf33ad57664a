"""A fake NI-DAQmx gRPC Device Server (``carbody sim-daq``) as strict as the driver where carbody depends on it.

- :mod:`.server` — :class:`FakeDaqServer`: the ``NiDAQmx`` gRPC service, task state model,
  sessions, clock, buffer, faults;
- :mod:`.catalogue` — products and benches as data (which device is where);
- :mod:`.channels` — channel types (one handler per ``Create…Chan`` RPC) and their verify rules;
- :mod:`.physics` — what the channels measure (the train chain; the lab bench plugs in its own);
- :mod:`.errors` — DAQmx codes and texts.

``logger.nidaq`` never imports this package; the ``sim://`` address is resolved by
:mod:`logger.daq_source`.
"""

from .catalogue import PRODUCTS, TRAIN_BENCH, Bench, ChassisSpec, Device, ModuleSpec, module_spec, register_product
from .channels import CHANNEL_TYPES, VERIFIERS, Channel, channel_type, verifier
from .errors import INJECTABLE_CODES, DaqmxFailure
from .physics import Physics, TrainPhysics, default_waveform
from .server import (REMOVAL_CODES, REMOVAL_S, DriverError, FailCall, FakeDaqServer, Freeze, Silence, Stall, Unplug,
                     coerce_9233_rate, coerce_rate, inject)

__all__ = ["Bench", "CHANNEL_TYPES", "Channel", "ChassisSpec", "DaqmxFailure", "Device", "DriverError", "FailCall",
           "FakeDaqServer", "Freeze", "REMOVAL_CODES", "REMOVAL_S", "INJECTABLE_CODES", "ModuleSpec", "PRODUCTS", "Physics", "Silence", "Stall", "TRAIN_BENCH",
           "TrainPhysics", "Unplug", "VERIFIERS", "channel_type", "coerce_9233_rate", "coerce_rate",
           "default_waveform", "inject", "module_spec", "register_product", "verifier"]

"""What the fake serves, as data: products (chassis and modules) and a bench (which device where).

The lab's simulated bench (issue 16) adds its modules (NI 9234, 9263, 9219) and a cDAQ-9174 bench
with :func:`register_product` and a :class:`Bench` of its own, in its own module; nothing here
needs to change for that (see docs/ni-daq.md, "Extending the fake").

Sources of the numbers: NI 9233 and NI 9234 datasheets / user manuals (channels, ±5 V input, AC
coupling only on the 9233, IEPE 2 mA), NI KB "Valid Sampling Rates for the NI 9233, NI 9234, and
NI 9237" (rates), domain reference §1. Values the datasheet gives and we have not checked on
hardware are marked *inferred*.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..config import NI9233_RATES_HZ  # 100 kS/s ÷ 2, 3 and 50 kS/s ÷ 2…25 (NI KB above)


@dataclass(frozen=True)
class ModuleSpec:
    """A C Series module as the driver sees it."""

    product_type: str  # DAQmx Dev.ProductType, e.g. "NI 9233"
    ai: int = 0  # analog input channels ai0…
    ao: int = 0  # analog output channels ao0…
    rates_hz: tuple[float, ...] = ()  # valid sample rates; a request is coerced up to the next
    input_range_v: float = 5.0  # ± full scale of an input channel
    couplings: frozenset[str] = frozenset({"AC"})  # allowed AI.Coupling values
    iepe_currents_a: tuple[float, ...] = ()  # allowed AI.Excit.Val for IEPE (internal source)
    #: channel types (the Create…Chan RPC names) the module accepts; handlers in ``channels.py``.
    channel_types: frozenset[str] = frozenset()
    #: idle-channel noise, V r.m.s. (NI 9233 datasheet: ≈ 30 µV r.m.s. at 50 kS/s — inferred, used
    #: for the dead-channel model and the check's noise-floor threshold)
    noise_floor_v_rms: float = 30e-6
    reports_iepe_status: bool = False  # AI.OpenChanDetect / IEPE open-short status (the 9233 has none)
    #: The converter: device scaling coefficients, code → volts, ascending powers, as the driver
    #: reports them (AI.DevScalingCoeff), and the code width. Every value the module gives is one
    #: of its codes; a scaled read is this polynomial of the code through the sensor's scaling.
    #: Empty: no converter modelled (values unquantised, raw reads refused by the fake).
    code_coefficients: tuple[float, ...] = ()
    code_bits: int = 24


@dataclass(frozen=True)
class ChassisSpec:
    product_type: str  # "cDAQ-9171"
    slots: int = 1
    bus: str = "USB"  # bus-powered USB: a replug power-cycles its modules


@dataclass(frozen=True)
class Device:
    """One device of a bench: a chassis (``chassis=""``) or a module in a chassis slot."""

    name: str  # DAQmx device name, "cDAQ1Mod1"
    product_type: str
    serial: int
    chassis: str = ""
    slot: int = 0


@dataclass(frozen=True)
class Bench:
    """The devices the server shows (System.Devices order)."""

    devices: tuple[Device, ...]
    description: str = ""

    def device(self, name: str) -> Device | None:
        return next((d for d in self.devices if d.name == name), None)

    def modules(self) -> tuple[Device, ...]:
        return tuple(d for d in self.devices if d.chassis)


PRODUCTS: dict[str, ModuleSpec | ChassisSpec] = {}


def register_product(spec: ModuleSpec | ChassisSpec) -> None:
    """Make a product known to the fake (idempotent for the same spec)."""
    PRODUCTS[spec.product_type] = spec


def module_spec(product_type: str) -> ModuleSpec | None:
    s = PRODUCTS.get(product_type)
    return s if isinstance(s, ModuleSpec) else None


register_product(ChassisSpec("cDAQ-9171", slots=1))
register_product(ChassisSpec("cDAQ-9174", slots=4))
register_product(ModuleSpec(
    "NI 9233", ai=4, rates_hz=NI9233_RATES_HZ, input_range_v=5.0, couplings=frozenset({"AC"}),
    iepe_currents_a=(0.002,), channel_types=frozenset({"CreateAIAccelChan", "CreateAIVoltageChan"}),
    # 24-bit delta-sigma converter over ±5 V (NI 9233 specifications): 5 V / 2²³ per code. The
    # +0.021 % gain and −3.1 µV offset are an *invented* calibration (not a real module's), so that
    # a reader assuming the nominal polynomial instead of the recorded one is caught by the tests.
    code_coefficients=(-3.1e-6, 5.0 / 2 ** 23 * 1.00021, 0.0, 0.0),
))
# An NI 9234 for tests of the "wrong module" refusal; its rates: 13.1072 MHz / 256 / n, n = 1…31.
register_product(ModuleSpec(
    "NI 9234", ai=4, rates_hz=tuple(sorted(13_107_200.0 / 256 / n for n in range(1, 32))), input_range_v=5.0,
    couplings=frozenset({"AC", "DC"}), iepe_currents_a=(0.002,),
    channel_types=frozenset({"CreateAIAccelChan", "CreateAIVoltageChan"}),
))

TRAIN_BENCH = Bench(
    (Device("cDAQ1", "cDAQ-9171", 0x01C0FFEE), Device("cDAQ1Mod1", "NI 9233", 0x01F2A3B4, chassis="cDAQ1", slot=1)),
    description="cDAQ-9171 + NI 9233 at cDAQ1Mod1 (the train chain, thesis section 8.1)",
)


def train_bench(module_product_type: str = "NI 9233", module_serial: int = 0x01F2A3B4,
                chassis_serial: int = 0x01C0FFEE) -> Bench:
    return Bench((Device("cDAQ1", "cDAQ-9171", chassis_serial),
                  Device("cDAQ1Mod1", module_product_type, module_serial, chassis="cDAQ1", slot=1)),
                 description=TRAIN_BENCH.description)


__all__ = ["Bench", "ChassisSpec", "Device", "ModuleSpec", "NI9233_RATES_HZ", "PRODUCTS", "TRAIN_BENCH",
           "module_spec", "register_product", "train_bench"]

import pytest

from logger.lab.sim_devices import FAST_SPEEDUP, BenchHardware, LabFakeServer


@pytest.fixture
def lab_server():
    """Start fake lab servers (fast clocks) on demand; all stopped at the end."""
    servers = []

    def make(bars=False, **kw):
        kw.setdefault("speedup", FAST_SPEEDUP)
        faults = kw.pop("faults", ())
        s = LabFakeServer(0, hardware=BenchHardware(bars=bars, **kw), faults=faults).start()
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop(grace=0.1)
    # The fake answers UNIMPLEMENTED for what it does not implement: the lab acquisition must
    # not depend on a call the fake cannot vouch for (it would pass only by leniency).
    for s in servers:
        assert s.unimplemented_calls == [], f"the lab acquisition called unimplemented RPCs: {s.unimplemented_calls}"


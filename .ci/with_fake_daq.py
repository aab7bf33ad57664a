"""Run a command against the fake NI-DAQmx gRPC server (``carbody sim-daq``): the hardware tier
of the long checks (tests/logger/ni/test_hardware.py --daq=grpc://...), so that it runs on every
CI pass and cannot rot before a real chassis is plugged in.

    python .ci/with_fake_daq.py PYTHON -m pytest tests/logger/ni/test_hardware.py --daq={grpc}

``{grpc}`` in the command is replaced by the server's ``grpc://127.0.0.1:PORT``. The server is
started on a free port, and stopped (SIGTERM, then kill) when the command ends; the exit status
is the command's.
"""

from __future__ import annotations

import subprocess
import sys


def main(argv: list[str]) -> int:
    if not argv:
        raise SystemExit(__doc__)
    server = subprocess.Popen([sys.executable, "-m", "processing.cli", "sim-daq"], stdout=subprocess.PIPE, text=True)
    try:
        address = (server.stdout.readline() if server.stdout else "").strip()
        if not address.startswith("grpc://"):
            print(f"with_fake_daq: the fake server did not start (said {address!r})", file=sys.stderr)
            return 2
        return subprocess.call([a.replace("{grpc}", address) for a in argv])
    finally:
        server.terminate()
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""A router started on a port still held (a restart while the old listener's sockets close)
waits for it rather than failing at once."""

import socket
import subprocess
import sys
import time

from tests.conftest import ON_THE_BUS

pytestmark = ON_THE_BUS


def test_the_router_waits_for_its_port_to_free():
    held = socket.socket()
    held.bind(("127.0.0.1", 0))
    held.listen()
    port = held.getsockname()[1]
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--listen",
                               f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(2.5)
        assert router.poll() is None  # still waiting, not failed
        held.close()
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        else:
            raise AssertionError("the router never listened once the port was free")
        time.sleep(1.5)  # its "listening" line follows the bind
    finally:
        router.terminate()
        out, _ = router.communicate(timeout=20)
    assert "[router] port in use; waiting for it to free" in out
    assert f"listening on ['tcp/127.0.0.1:{port}']" in out

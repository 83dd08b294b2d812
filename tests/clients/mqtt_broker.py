"""An MQTT broker on loopback: amqtt's, a child process on a free port, stopped by its PID."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess, wait_for

CONFIG = """\
listeners:
  default:
    type: tcp
    bind: 127.0.0.1:{port}
plugins:
  amqtt.plugins.authentication.AnonymousAuthPlugin:
    allow_anonymous: true
"""


class MqttBroker:
    """``start()`` runs amqtt on 127.0.0.1:``port`` (anonymous access) and waits until it
    accepts connections; ``stop()`` ends it; ``start()`` again brings it back on that port."""

    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        config = tmp / "amqtt.yaml"
        config.write_text(CONFIG.format(port=self.port))
        script = Path(sys.executable).with_name("amqtt")
        self.process = ChildProcess([str(script), "-c", str(config)], log=tmp / "amqtt.log")

    def start(self) -> MqttBroker:
        self.process.start()
        wait_for(self._accepts, 30.0, what="the MQTT broker")
        return self

    def _accepts(self) -> bool:
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                return True
        except OSError:
            return False

    def stop(self) -> None:
        self.process.stop()

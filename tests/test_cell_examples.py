"""The integrator's page (docs/cell_integration.md): its MQTT and OPC UA client examples, run as written
against a live stream published to a real mosquitto and our OPC UA server."""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
import threading
import time

import pytest

from har_utils.core.paths import project_root
from har_utils.live.broker import free_port
from har_utils.live.runner import FeatureReplaySource, LiveOptions, run_live
from har_utils.live.targets import open_outlets
from har_utils.sim.simulator import write_synthetic_dataset
from live_models import train_predictor
from mqtt_parts import running_broker

PAGE = project_root() / "docs" / "cell_integration.md"
CLIENT_URI = "urn:example.org:FreeOpcUa:opcua-asyncio"  # asyncua's default application URI


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)


class Reader(threading.Thread):
    """Collects a child process's output lines."""

    def __init__(self, proc):
        super().__init__(daemon=True)
        self.proc, self.lines = proc, []
        self.start()

    def run(self):
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def wait_for(self, pattern: str, timeout: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(re.search(pattern, line) for line in self.lines):
                return True
            if self.proc.poll() is not None and not self.is_alive():
                return False
            time.sleep(0.1)
        return False


@pytest.mark.slow  # two client processes, a broker, a server and a training: most of a minute
def test_the_pages_two_client_examples_are_short_and_receive_the_stream(tmp_path, monkeypatch):
    mqtt_example, opcua_example = _blocks()
    for code in (mqtt_example, opcua_example):
        lines = [line for line in code.splitlines() if line.strip()]
        assert len(lines) <= 20, "an example the integrator reads at a glance"
    pytest.importorskip("asyncua")
    from asyncua.crypto.cert_gen import setup_self_signed_certificate
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key, cert = tmp_path / "client_key.pem", tmp_path / "client_cert.der"
    asyncio.run(
        setup_self_signed_certificate(
            key, cert, CLIENT_URI, "localhost", [ExtendedKeyUsageOID.CLIENT_AUTH], {"commonName": "integrator"}
        )
    )
    ds = write_synthetic_dataset("ech", tmp_path / "ds", seed=5, runs_per_operator=1, scale=0.3)
    lstm = train_predictor(ds, "lstm1s", "all", window=6)
    opcua_port = free_port()
    with running_broker(tmp_path / "broker") as state:
        for name, value in {
            "HAR_MQTT_USER": state.user,
            "HAR_MQTT_PASSWORD": state.password,
            "HAR_MQTT_PORT": str(state.port),
            "HAR_OPCUA_USER": "cell",
            "HAR_OPCUA_PASSWORD": "pw-of-the-cell",
            "CERT": str(cert),
            "KEY": str(key),
            "HAR_OPCUA_URL": f"opc.tcp://127.0.0.1:{opcua_port}/har",
        }.items():
            monkeypatch.setenv(name, value)  # the recogniser's and the clients' credentials alike
        outlets = open_outlets(
            [f"mqtt://127.0.0.1:{state.port}/har", f"opcua://127.0.0.1:{opcua_port}/har?pki={tmp_path / 'pki'}"],
            model_id="doc-model",
        )
        procs = []
        try:
            for code in (mqtt_example, opcua_example):
                procs.append(
                    subprocess.Popen(
                        [sys.executable, "-c", code],
                        stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT,
                        text=True,
                        env=dict(os.environ),
                    )
                )
            mqtt_out, opcua_out = Reader(procs[0]), Reader(procs[1])
            # both subscribed: the retained status reached the MQTT client, the initial value the OPC UA one
            assert mqtt_out.wait_for(r"^har/station1/status "), mqtt_out.lines
            assert opcua_out.wait_for(r"^ActionName"), opcua_out.lines
            source = FeatureReplaySource(ds, ds.recording_ids[1], realtime=False, stop=80)
            run_live(source, lstm, LiveOptions(stall_periods=1000, model_id="doc-model"), publish=outlets)
            assert mqtt_out.wait_for(r"^har/station1/prediction \w+ 0\.\d+"), mqtt_out.lines[-5:]
            assert mqtt_out.wait_for(r"^har/station1/segment \w+"), mqtt_out.lines[-5:]
            assert opcua_out.wait_for(r"^ActionChanged \w+ \d+"), opcua_out.lines[-5:]
            assert opcua_out.wait_for(r"^ActionName \w+"), opcua_out.lines[-5:]
        finally:
            for p in procs:
                p.kill()
                p.wait(10)
            outlets.close()

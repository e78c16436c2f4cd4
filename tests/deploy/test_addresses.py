"""dns:/// model addresses: accepted by the project file, balanced round_robin by the model client, retries kept."""

from __future__ import annotations

import json

import pytest

from loom import Model
from loom._exceptions import LoomError
import loom.client
from loom.client import MODEL_CHANNEL_OPTIONS, MODEL_DNS_CHANNEL_OPTIONS, MODEL_RETRY_POLICY, GrpcModelClient
from loom.project import load_project
from loom.services.model_host import build_server

PROJECT = """
name: p
models:
  glass: {{address: "{address}"}}
"""


class Pane(Model):
    def setup(self):
        self.add_input("width", unit="m", default=0.8)
        self.add_output("mass", unit="kg", depends_on=["width"])

    def evaluate(self, inputs):
        return {"mass": 2.0 * inputs["width"]}


@pytest.mark.parametrize("address", ["dns:///glass:50071", "glass:50071", "dns:///10.0.0.5:1"])
def test_project_accepts_host_port_and_dns(address, tmp_path):
    (tmp_path / "p.yaml").write_text(PROJECT.format(address=address))
    assert load_project(tmp_path / "p.yaml").models["glass"].address == address


@pytest.mark.parametrize(("address", "form"), [("dns:///glass", "dns:///host:port"),
                                              ("dns:///:50071", "dns:///host:port"),
                                              ("dns:///glass:0", "dns:///host:port"),
                                              ("dns://glass:50071", "host:port")])
def test_project_refuses_other_addresses(address, form, tmp_path):
    (tmp_path / "p.yaml").write_text(PROJECT.format(address=address))
    with pytest.raises(LoomError, match=f"is not of the form {form} \\(port 1 to 65535\\)"):
        load_project(tmp_path / "p.yaml")


def _service_config(options) -> dict:
    return json.loads(dict(options)["grpc.service_config"])


def test_dns_address_gets_round_robin_and_keeps_the_retries(monkeypatch):
    plain, balanced = _service_config(MODEL_CHANNEL_OPTIONS), _service_config(MODEL_DNS_CHANNEL_OPTIONS)
    assert "loadBalancingConfig" not in plain
    assert balanced["loadBalancingConfig"] == [{"round_robin": {}}]
    assert balanced["methodConfig"] == plain["methodConfig"]
    assert balanced["methodConfig"][0]["retryPolicy"] == MODEL_RETRY_POLICY
    assert {k for k, _ in MODEL_CHANNEL_OPTIONS} <= {k for k, _ in MODEL_DNS_CHANNEL_OPTIONS}

    chosen = []
    real = loom.client.channel
    monkeypatch.setattr(loom.client, "channel", lambda address, *a, **kw: chosen.append(kw["options"]) or
                        real(address, *a, **kw))
    served = build_server(Pane(), name="glass")
    served.server.start()
    try:
        for address in (f"dns:///127.0.0.1:{served.port}", f"127.0.0.1:{served.port}"):
            client = GrpcModelClient(address, name="glass")
            try:
                assert client.describe().name == "Pane"
            finally:
                client.close()
    finally:
        served.server.stop(0)
    assert chosen == [MODEL_DNS_CHANNEL_OPTIONS, MODEL_CHANNEL_OPTIONS]

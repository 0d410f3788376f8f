"""Pieces of `icoil hil` that run without a VM: the guest script, the commands, the scaled
safety configs, and the launcher's refusal to run without a set-up."""

from __future__ import annotations


import pytest

from vehicle_bridge import hil
from vehicle_bridge.cli import hil_main, scaled_bridge_config, scaled_ecu_config
from vehicle_bridge.errors import ConfigError


def test_guest_script_runs_only_the_can_endpoints_on_vcan0(tmp_path):
    text = hil.guest_script(tmp_path, 100.0, 3.0)
    assert "ip link add dev vcan0 type vcan" in text and "modprobe virtio_net" in text
    assert text.count("--channel vcan0") == 2 and "--plant twin" in text and "--auto-enable" in text
    assert "--timeout-scale 3.0" in text and f"{tmp_path}/stop" in text
    assert "cli_main twin" not in text and "cli_main drive" not in text  # the twin and the controller stay on the host
    # no guest router: both are clients of the host's router; both run the same HIL rate profile
    assert "cli_main router" not in text and text.count("--zenoh-mode client --connect tcp/10.0.2.2:7447") == 2
    assert text.count("--can-rates hil") == 2 and "--status-rate 10.0" in text


def test_host_endpoints_run_the_nominal_rates(tmp_path):
    cmds = hil.can_endpoint_commands({"ecu": ["--connect", "x"], "bridge": ["--connect", "x"]}, tmp_path)
    assert all("--can-rates" in c and c[c.index("--can-rates") + 1] == "nominal" for c in cmds.values())


def test_timeout_scale_multiplies_every_timeout_and_refuses_below_one():
    b, e = scaled_bridge_config(3.0), scaled_ecu_config(3.0)
    assert b.gate.cmd_timeout_s == pytest.approx(0.24) and b.rx.timeout_min_s == pytest.approx(0.3)
    assert e.safety.cmd_timeout_s == pytest.approx(0.3) and e.safety.heartbeat_timeout_s == pytest.approx(0.75)
    assert scaled_bridge_config(1.0).gate.cmd_timeout_s == pytest.approx(0.08)
    with pytest.raises(ConfigError):
        scaled_bridge_config(0.5)


def test_hil_without_a_set_up_says_so(tmp_path, capsys):
    if hil.vcan_on_host():
        pytest.skip("this kernel has vcan: the VM path is not needed")
    rc = hil_main(["--where", "vm", "--cache", str(tmp_path / "empty"), "--logs", str(tmp_path / "logs")])
    assert rc == 2 and "setup" in capsys.readouterr().err


def test_loop_probe_pairs_each_hop_once():
    """state -> odom -> cmd -> actuation chains; an odometry without a new state, or a
    republished actuation, pairs with nothing."""
    from vehicle_bridge.hil_probe import LoopProbe

    p, ms = LoopProbe(), 1_000_000
    for base in (0, 50 * ms):
        p.on_state(base)
        p.on_odom(base + 10 * ms)
        p.on_odom(base + 12 * ms)        # no new state: not an uplink sample
        p.on_cmd(base + 30 * ms)
        p.on_actuation(base + 45 * ms)
        p.on_actuation(base + 47 * ms)   # a republish: not paired
    s = p.summary()
    assert {h: s[h]["n"] for h in s} == {"uplink": 2, "controller": 2, "downlink": 2, "loop": 2}
    assert (s["uplink"]["p50"], s["controller"]["p50"], s["downlink"]["p50"], s["loop"]["max"]) == (10.0, 20.0, 15.0, 45.0)
    assert LoopProbe().summary() == {}

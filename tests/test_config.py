"""Deployment files: defaults, overrides, and errors that name the file, the key and the fix."""

from __future__ import annotations

import re

import pytest

from blimp_core.base import config
from blimp_core.base.sections import vehicle_value
from conftest import ROOT, blimp, blimp_here


def write(tmp_path, text: str):
    path = tmp_path / "dep.toml"
    path.write_text(text)
    return path


MINIMAL = '[deployment]\nname = "t"\n[processes.echo]\napp = "demo_echo"\n'


def test_demo_loads_with_defaults_filled():
    dep = config.load(ROOT / "deploy/demo.toml")
    assert dep.name == "demo" and dep.vehicles == ["v1"]
    assert list(dep.processes) == ["router", "echo", "source"]
    assert dep.processes["source"]["main"] is True and dep.processes["echo"]["main"] is False
    assert dep.processes["echo"]["vehicle"] == "v1"
    assert dep["zenoh"]["multicast_scouting"] is False
    assert dep["launcher"]["stop_timeout"] == 5.0


def test_overrides_parse_toml_values_and_plain_strings(tmp_path):
    dep = config.load(write(tmp_path, MINIMAL), ["zenoh.mode=client", "demo_source.rate_hz=5",
                                                 'zenoh.connect=["tcp/127.0.0.1:1"]', "processes.echo.required=false"])
    assert dep["zenoh"]["mode"] == "client"
    assert dep["demo_source"]["rate_hz"] == 5.0 and isinstance(dep["demo_source"]["rate_hz"], float)
    assert dep["zenoh"]["connect"] == ["tcp/127.0.0.1:1"]
    assert dep.processes["echo"]["required"] is False


@pytest.mark.parametrize("text, overrides, message", [
    (MINIMAL + "[zenoh]\nmde = 'peer'\n", [], "[zenoh]: unknown key 'mde'"),
    (MINIMAL + "[zenohh]\n", [], "unknown section [zenohh]"),
    (MINIMAL, ["zenoh.mode=pear"], "[zenoh] mode: expected one of 'peer', 'client', got 'pear'"),
    (MINIMAL, ["demo_source.rate_hz=-1"], "[demo_source] rate_hz: expected a number in [0.1, 10000.0], got -1"),
    (MINIMAL, ["zenoh.connect=[1, 2]"], "[zenoh] connect: expected a list of strings"),
    (MINIMAL, ["launcher.max_restarts=true"], "[launcher] max_restarts: expected an integer"),
    ('[processes.echo]\napp = "demo_echo"\n', [], "[deployment] name: missing, expected a string"),
    ('[deployment]\nname = "t"\n[processes.x]\napp = "nope"\n', [], "[processes.x] app: expected one of 'router'"),
    (MINIMAL + '[processes.y]\napp = "demo_echo"\nvehicle = "v9"\n', [], "vehicle: 'v9' is not in"),
    (MINIMAL, ["deployment.vehicles=[\"Bad Name\"]"], "names are lower-case"),
    (MINIMAL, ["nodot"], "expected section.key=value"),
    ("not = [toml", [], "not valid TOML"),
    # A start of two numbers passed and the simulator died in its log; a start outside the room
    # was flown; a room of two coordinates named no file
    (MINIMAL, ["sim.start=[0.0, 0.0]"], "[sim] start: expected a list of 4 numbers, got [0.0, 0.0]"),
    (MINIMAL, ["sim.start=[0.0, 0.0, 9.0, 0.0]"], "[sim] start [0.0, 0.0, 9.0, 0.0]: x, y, z outside the room"),
    (MINIMAL, ["flight.volume_max=[3, 3]"], "[flight] volume_max: expected a list of 3 numbers, got [3, 3]"),
    (MINIMAL, ["flight.volume_max=[3, 3, -1]"], "[flight] volume_min [-3.0, -3.0, 0.0] must be below volume_max"),
    # What a composed process runs
    (MINIMAL + '[processes.c]\napp = "compose"\nnodes = ["e"]\n', [], "[processes.c] nodes: 'e' is not a process"),
    (MINIMAL + '[processes.c]\napp = "compose"\n', [], "[processes.c] nodes: a composed process runs at least one"),
    (MINIMAL + '[processes.s]\napp = "plant_sim"\n[processes.c]\napp = "compose"\nnodes = ["s"]\n', [],
     "'s' (plant_sim) runs a loop of its own"),
    (MINIMAL + '[processes.e]\napp = "estimator"\n[processes.c]\napp = "compose"\nnodes = ["e"]\n'
     '[processes.d]\napp = "compose"\nnodes = ["e"]\n', [], "'e' is run by [processes.c] already"),
    (MINIMAL + '[zenoh]\ntls_root_ca = "ca.pem"\n[processes.e]\napp = "estimator"\n[processes.c]\napp = "compose"\n'
     'nodes = ["e"]\n', [], "composed nodes share one Zenoh session, so one TLS identity"),
])
def test_errors_name_file_and_key(tmp_path, text, overrides, message):
    path = write(tmp_path, text)
    with pytest.raises(config.ConfigError) as info:
        config.load(path, overrides)
    assert message in str(info.value)
    if "--set" not in str(info.value):
        assert str(info.value).startswith(str(path))


def test_missing_file_says_where_to_look(tmp_path):
    with pytest.raises(config.ConfigError, match="no such deployment file"):
        config.load(tmp_path / "nope.toml")


def test_cli_stops_with_the_message_and_exit_2():
    result = blimp_here("launch", "deploy/demo.toml", "--set", "zenoh.mode=pear", "--out", "/nonexistent/never")
    assert result.returncode == 2
    assert "deploy/demo.toml: [zenoh] mode: expected one of 'peer', 'client', got 'pear'" in result.stderr


@pytest.mark.system
def test_a_half_secure_deployment_is_refused_before_anything_starts(tmp_path):
    """TLS keys with peer mode (the nodes then take direct, plain peer links around the router's ACL: an
    unauthenticated peer put armed frames that way), with a plain endpoint, or without an ACL: refused,
    naming what is open, with exit code 2 from the CLI."""
    assert config.load("deploy/sim-secure.toml")["zenoh"]["mode"] == "client"  # the shipped one is whole
    cases = [(["zenoh.mode=peer"], 'mode = "peer": each node would also take direct peer links'),
             (['zenoh.connect=["tcp/localhost:7448"]'], "are not tls/"),
             (['router.acl=""'], "[router] acl is empty"),
             (['zenoh.tls_identity_dir=""'], "tls_root_ca and tls_identity_dir go together")]
    for sets, words in cases:
        with pytest.raises(config.ConfigError, match=re.escape(words)):
            config.load("deploy/sim-secure.toml", sets)
    result = blimp("sim", "--config", "deploy/sim-secure.toml", "--set", "zenoh.mode=peer", "--out", str(tmp_path / "r"))
    assert result.returncode == 2 and "half-secure" in result.stderr and not (tmp_path / "r").exists()


def test_the_cli_says_what_it_needs():
    """`blimp scenario` with no name ran altitude-1 silently; `blimp mission load` without --file
    ended in a TypeError; `blimp status` never said what rate_hz is."""
    scenario = blimp_here("scenario")
    assert scenario.returncode == 2 and "which scenario?" in scenario.stderr and "altitude-1" in scenario.stderr
    load = blimp_here("mission", "load")
    assert load.returncode == 2 and "load needs --file MISSION.toml" in load.stderr and "Traceback" not in load.stderr
    status = blimp_here("status", "--help")
    assert status.returncode == 0 and "rate_hz (the input samples it handled per second" in " ".join(status.stdout.split())


def test_no_router_is_said_without_zenohs_source_paths():
    """The "no router" errors carried Zenoh's Rust source location (at /root/.cargo/.../orchestrator.rs:447.)."""
    from blimp_core.bus.session import zenoh_message
    from conftest import free_port

    raw = RuntimeError("Unable to connect to any of [Single(tcp/127.0.0.1:7999)]!  at /root/.cargo/git/checkouts/"
                       "zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:447.")
    assert zenoh_message(raw) == "Unable to connect to any of [Single(tcp/127.0.0.1:7999)]!"
    result = blimp_here("status", "--set", f'zenoh.connect=["tcp/127.0.0.1:{free_port()}"]')
    assert result.returncode != 0 and "no Zenoh router answers" in result.stderr and ".rs:" not in result.stderr


def test_a_switch_said_at_one_end_sets_the_other():
    """[sim] mocap / [mocap_bridge] source and [sim] radio / [radio_bridge] transport are one
    switch each in a simulated deployment: the one given sets the other; both given and disagreeing is
    an error naming both; a deployment without the simulator keeps its bridge's own."""
    d = config.load("deploy/sim.toml", ['sim.mocap="natnet"', 'sim.radio="serial"'])
    assert (d["mocap_bridge"]["source"], d["radio_bridge"]["transport"]) == ("natnet", "serial")
    d = config.load("deploy/sim.toml", ['mocap_bridge.source="natnet"', 'radio_bridge.transport="serial"'])
    assert (d["sim"]["mocap"], d["sim"]["radio"]) == ("natnet", "serial")
    d = config.load("deploy/sim.toml")
    assert (d["mocap_bridge"]["source"], d["radio_bridge"]["transport"]) == ("sim", "sim")
    with pytest.raises(config.ConfigError, match=r"\[sim\] mocap = 'natnet' and \[mocap_bridge\] source = 'sim' disagree"):
        config.load("deploy/sim.toml", ['sim.mocap="natnet"', 'mocap_bridge.source="sim"'])
    lab = config.load("deploy/lab.toml", check_key=False)
    assert (lab["mocap_bridge"]["source"], lab["radio_bridge"]["transport"]) == ("natnet", "serial")


def test_a_composed_process_is_started_instead_of_its_nodes():
    d = config.load("deploy/sim-composed.toml")
    assert list(d.started()) == ["router", "sim", "mocap", "radio", "chain"]
    assert {"estimator", "sequencer", "altitude", "planar"} <= set(d.processes)  # each still a node of the graph
    assert d.process_of("altitude") == "chain" and d.process_of("radio") == "radio"
    # blimp experiment disables the sequencer and the controllers: the composed process runs what is left
    d = config.load("deploy/sim-composed.toml", [f"processes.{n}.enabled=false" for n in ("sequencer", "altitude", "planar")])
    assert d.composed["chain"]["nodes"] == ["estimator"]
    d = config.load("deploy/sim-composed.toml", [f"processes.{n}.enabled=false"
                                                 for n in ("estimator", "sequencer", "altitude", "planar")])
    assert "chain" not in d.started()


def test_every_shipped_deployment_loads():
    """deploy/*.toml as shipped (the lab's radio keys are the lab's to make: not read)."""
    for path in sorted((ROOT / "deploy").glob("*.toml")):
        assert config.load(path, check_key=False).processes, path


FLEET = ROOT / "deploy/sim-fleet.toml"


def test_a_fleet_names_each_blimps_address_mission_and_key():
    """[radio_bridge] dest64, key_file, serial_port and [sequencer] mission as a table by
    vehicle; the bridges of both vehicles composed in one process."""
    d = config.load(FLEET)
    assert vehicle_value(d.sections, "radio_bridge", "dest64", "v2") == "0013A20040B1A2D4"
    assert vehicle_value(d.sections, "sequencer", "mission", "v1").endswith("fleet-west.toml")
    assert d.composed["bridges"]["nodes"] == ["mocap", "mocap-2", "radio", "radio-2"]
    assert {d.processes[n]["vehicle"] for n in d.composed["bridges"]["nodes"]} == {"v1", "v2"}
    one = config.load(ROOT / "deploy/sim.toml")  # a string: every vehicle's
    assert vehicle_value(one.sections, "radio_bridge", "dest64", "v1") == "000000000000FFFF"


@pytest.mark.parametrize("sets, message", [
    (['radio_bridge.dest64={ v1 = "0013A20040B1A2C3" }'], "[radio_bridge] dest64: no value for vehicle 'v2'"),
    (['radio_bridge.dest64={ v1 = "0013A20040B1A2C3", v2 = "0013A20040B1A2D4", v3 = "0013A20040B1A2D5" }'],
     "[radio_bridge] dest64: 'v3' is not in [deployment] vehicles"),
    (['radio_bridge.dest64={ v1 = "0013A20040B1A2C3", v2 = "13A2" }'],
     "[radio_bridge] dest64 of v2: '13A2' is not a 64-bit address (16 hex digits"),
    (['radio_bridge.dest64="0013A20040B1A2C3"'], "the blimps of v1, v2 share serial_port 'xbee' but not each its own "
                                                 "address"),
    (["radio_bridge.api_mode=0"], "a module in transparent mode sends to its one DH/DL"),
    (['processes.bridges.nodes=["mocap", "mocap-2", "radio"]', 'processes.radios.app="compose"',
      'processes.radios.nodes=["radio-2"]'], "the radio bridges radio, radio-2 share serial_port 'xbee'"),
    (['radio_bridge.dest64=[1, 2]'], "[radio_bridge] dest64: expected a string, or a table of strings by vehicle"),
])
def test_a_fleet_deployment_that_cannot_fly_is_refused_naming_the_key(sets, message):
    with pytest.raises(config.ConfigError) as err:
        config.load(FLEET, sets)
    assert message in str(err.value) and "sim-fleet.toml" in str(err.value)
    # each blimp through its own host XBee (one port each) needs no composed process
    config.load(FLEET, ['radio_bridge.serial_port={ v1 = "xbee-1", v2 = "xbee-2" }',
                        'processes.bridges.nodes=["mocap", "mocap-2", "radio"]', 'processes.radios.app="compose"',
                        'processes.radios.nodes=["radio-2"]'])

"""Every file a deployment names is bounded: a regular file (a FIFO or a device refused at once, naming
it, never read), at most its size (a key 64 bytes, a TOML file 1 MB), nested at most 16 deep, a mission
at most 1000 waypoints; the controllers' and the plant's parameter files checked with the deployment,
before anything starts. Each refusal names the file and what is wrong."""

from __future__ import annotations

import os

import pytest

from blimp_core.base import config
from blimp_core.base.config import ConfigError, parse_toml, read_toml
from blimp_core.gnc.mission import MAX_WAYPOINTS, MissionError, Volume, load_mission
from blimp_core.models.params import ParamError, load_param_file
from conftest import ROOT, blimp

ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)


def _key(path) -> config.Deployment:
    return config.load(ROOT / "deploy/lab.toml", [f'radio_bridge.key_file="{path}"'])


def test_a_key_file_that_is_a_device_a_fifo_or_too_large_is_refused_at_once_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=r"key_file: /dev/zero: a device, not a regular file: a radio key file"):
        _key("/dev/zero")
    fifo = tmp_path / "key.fifo"
    os.mkfifo(fifo)  # nobody writes it: a read would wait for ever (the test's timeout would say so)
    with pytest.raises(ConfigError, match=rf"{fifo}: a FIFO, not a regular file"):
        _key(fifo)
    big = tmp_path / "big.key"
    big.write_text("0" * 65)
    with pytest.raises(ConfigError, match=rf"{big}: larger than a radio key file may be \(64 bytes\)"):
        _key(big)
    folder = tmp_path / "keys"
    folder.mkdir()
    with pytest.raises(ConfigError, match=r"a folder, not a regular file"):
        _key(folder)
    good = tmp_path / "v1.key"
    good.write_text("00112233445566778899aabbccddeeff\n")
    assert config.radio_key(_key(good)) == bytes.fromhex("00112233445566778899aabbccddeeff")


def test_toml_files_are_bounded_in_size_and_nesting(tmp_path):
    huge = tmp_path / "huge.toml"
    huge.write_text("# " + "x" * config.TOML_LIMIT + "\n")
    with pytest.raises(MissionError, match=r"huge.toml: larger than a mission file .* \(1048576 bytes\)"):
        read_toml(huge, MissionError, "mission file")
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(MissionError, match=r"deep.toml: nested deeper than a mission file may be \(16 levels\)"):
        read_toml(deep, MissionError, "mission file")
    moderate = "x = " + "[" * 40 + "]" * 40  # parses, but deeper than any of the project's files
    with pytest.raises(ParamError, match="nested deeper"):
        parse_toml(moderate, ParamError, "text", "parameter file")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ParamError, match=r"binary.toml: not UTF-8 text \(byte 0\)"):
        load_param_file(binary)
    with pytest.raises(ParamError, match=r"/dev/zero: a device, not a regular file: a parameter file"):
        load_param_file("/dev/zero")
    with pytest.raises(ConfigError, match=r"a FIFO, not a regular file: a deployment file"):
        fifo = tmp_path / "deploy.fifo"
        os.mkfifo(fifo)
        config.load(fifo)


def test_a_mission_has_at_most_its_cap_of_waypoints(tmp_path):
    def mission(n: int):
        path = tmp_path / f"m{n}.toml"
        path.write_text("[mission]\nspeed = 0.1\n" + "".join(
            f"[[waypoint]]\nposition = [{(i % 10) * 0.1:.1f}, 0.0, 1.5]\n" for i in range(n)))
        return path

    assert len(load_mission(mission(MAX_WAYPOINTS), ROOM).waypoints) == MAX_WAYPOINTS
    with pytest.raises(MissionError, match=rf"{MAX_WAYPOINTS + 1} waypoints, more than a mission may have "
                                           rf"\({MAX_WAYPOINTS}\)"):
        load_mission(mission(MAX_WAYPOINTS + 1), ROOM)


def test_bad_parameter_and_mission_files_stop_a_run_before_anything_starts(tmp_path):
    """blimp sim and blimp launch check the files their nodes will read, exit 2 naming them, and start
    nothing (no run directory): the nodes died on them one by one, with the rest waiting."""
    not_toml = tmp_path / "shadow"
    not_toml.write_text("root:$6$abc:19000:0:99999:7:::\n")
    deep = tmp_path / "deep.toml"
    deep.write_text("[mission]\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    cases = [
        (["sim", "--set", f'vehicle.params_file="{not_toml}"'], f"{not_toml}: not valid TOML"),
        (["sim", "--set", 'vehicle.params_file="/dev/zero"'], "/dev/zero: a device, not a regular file"),
        (["sim", "--set", 'sim.plant_params="/dev/zero"'], "/dev/zero: a device, not a regular file"),
        (["sim", "--mission", str(deep)], f"{deep}: nested deeper than a mission file"),
        (["launch", "deploy/sim.toml", "--set", f'vehicle.params_file="{not_toml}"'], f"{not_toml}: not valid TOML"),
    ]
    for i, (args, said) in enumerate(cases):
        out = tmp_path / f"run{i}"
        result = blimp(*args, "--out", str(out), timeout=60)
        assert result.returncode == 2 and said in result.stderr and "Traceback" not in result.stderr, (args, result.stderr)
        assert not out.exists(), args

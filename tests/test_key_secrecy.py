"""The radio key never where another user can read it: not on a command line (every user sees them in
ps), not in a file another user may read, not on the terminal. `blimp radio provision` writes the key
file (0600) and prints a make line naming the file; the Makefile reads it into a header of a 0700 build
folder, umask 077, and every command it runs (each seen here through a logging shell, the silent ones
too) names the file, never the key."""

from __future__ import annotations

import stat
import subprocess

from conftest import ROOT, blimp


def test_a_provisioned_key_is_on_no_command_line_and_in_no_file_another_user_may_read(tmp_path):
    key_path = tmp_path / "keys" / "v1.key"
    provisioned = blimp("radio", "provision", "--config", "deploy/lab.toml", "--key-file", str(key_path), timeout=60)
    assert provisioned.returncode == 0, provisioned.stderr
    key = bytes.fromhex(key_path.read_text().strip())
    assert stat.S_IMODE(key_path.stat().st_mode) == 0o600 and len(key) == 16
    forms = [key.hex(), key.hex().upper(), ",".join(f"0x{b:02x}" for b in key), key.hex()[:8]]
    said = provisioned.stdout + provisioned.stderr
    assert not any(form in said for form in forms), said  # the terminal shows the make line, not the key
    assert f"make -C firmware -B avr KEY={key_path.resolve()}" in said
    assert f"make -C firmware -B stm32 KEY={key_path.resolve()}" in said

    commands = tmp_path / "commands.log"  # every command line make has a shell run, as ps would show it
    shell = tmp_path / "logging-sh"
    shell.write_text(f'#!/bin/sh\nprintf "%s\\n" "$*" >> {commands}\nexec /bin/sh "$@"\n')
    shell.chmod(0o755)
    build = tmp_path / "build"
    made = subprocess.run(["make", "-C", str(ROOT / "firmware"), "-B", f"SHELL={shell}", f"BUILD={build}",
                           f"KEY={key_path}", "avr", "stm32"], capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stdout[-2000:] + made.stderr[-2000:]
    ran = commands.read_text()
    assert "avr-gcc" in ran and "arm-none-eabi-gcc" in ran and str(key_path) in ran  # the log saw the build
    assert not any(form in ran + made.stdout + made.stderr for form in forms)

    keyed = build / "keyed-v1"
    assert stat.S_IMODE(keyed.stat().st_mode) == 0o700
    images = [keyed / "avr" / "blimp-fio.elf", keyed / "avr" / "blimp-fio.hex", keyed / "stm32f103" / "blimp-v2.elf",
              keyed / "stm32f103" / "blimp-v2.bin"]
    assert key in images[0].read_bytes() and key in images[3].read_bytes()  # the images do hold it
    for path in [keyed, *keyed.rglob("*")]:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode & 0o077 == 0, f"{path} is mode {mode:o}"
    # and no file another user may read anywhere under the build holds the key, in bytes or as text
    for path in build.rglob("*"):
        if path.is_file() and path.stat().st_mode & 0o004:
            data = path.read_bytes()
            assert key not in data and not any(form.encode() in data for form in forms[:3]), path


def test_a_key_file_that_is_no_key_stops_the_build_naming_it(tmp_path):
    bad = tmp_path / "v1.key"
    bad.write_text("not a key\n")
    made = subprocess.run(["make", "-C", str(ROOT / "firmware"), f"BUILD={tmp_path / 'build'}", f"KEY={bad}", "avr"],
                          capture_output=True, text=True, timeout=120)
    assert made.returncode != 0 and f"error: KEY={bad} is not a radio key (32 hex digits" in made.stderr, made.stderr
    assert not (tmp_path / "build" / "keyed-v1" / "avr").exists()

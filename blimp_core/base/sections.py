"""Every section and key a deployment file may hold, each declared once with its type, default, range
and a line of doc; the processes a deployment can run (APPS) and those that can share a process
(COMPOSABLE); and the helpers that read one value as a node needs it (a key given per vehicle, the
pipelined loop's delay in steps)."""

from __future__ import annotations

from typing import Any

from blimp_core.base import topics
from blimp_core.base.keys import Key

# the per-vehicle outputs a run can log sample by sample ([recording] samples)
SAMPLE_OUTPUTS = (topics.POSE, topics.RANGE, topics.STATE, topics.SETPOINT, topics.CMD_ALTITUDE, topics.CMD_PLANAR,
                  topics.MOTORS, topics.FAILSAFE, topics.BATTERY, topics.MISSION_STATUS, topics.RADIO_STATUS)

# ---------------------------------------------------------------- the sections

SECTIONS: dict[str, dict[str, Key]] = {
    "deployment": {
        "name": Key(str, doc="names the run directory and the launcher's keys"),
        "vehicles": Key(list, ["v1"], item=str, doc="vehicle names; keys live under blimp/<vehicle>/"),
        "run_root": Key(str, "runs", doc="run directories are created under this folder"),
    },
    "zenoh": {
        "mode": Key(str, "peer", choices=("peer", "client")),
        "listen": Key(list, ["tcp/127.0.0.1:0"], item=str, doc="endpoints each node listens on"),
        "connect": Key(list, ["tcp/127.0.0.1:7447"], item=str, doc="endpoints each node connects to (the router)"),
        "multicast_scouting": Key(bool, False, doc="off: loopback and configured endpoints only"),
        "namespace": Key(str, "", doc="prefix of every key on the wire; isolates test runs"),
        "lease_ms": Key(int, 10000, lo=500, hi=600000, doc="link lease: how fast a hung peer is seen dead"),
        "tls_root_ca": Key(str, "", doc="CA certificate: every link is mutual TLS (tls/ endpoints) with certificates "
                           "it signed; empty: no TLS. deploy/make-certs.sh makes them"),
        "tls_identity_dir": Key(str, "", doc="directory of <identity>.pem/.key: a node's identity is its app "
                                "(radio_bridge, ...), the launcher's 'launcher', the blimp CLI's 'operator'"),
    },
    "router": {
        "listen": Key(list, [], item=str, doc="endpoints of the router; empty: the zenoh.connect endpoints"),
        "acl": Key(str, "", doc="JSON5 file with Zenoh's access_control block (deploy/zenoh/acl.json5): who may "
                   "put what, by certificate common name; empty: no access control"),
    },
    "time": {
        "mode": Key(str, "wall", choices=("wall", "sim"), doc="sim: time follows blimp/clock"),
        "data_driven": Key(bool, True, doc="sim: the nodes driven by their inputs alone (estimator, sequencer, "
                           "controllers) take simulated time from the stamps they handle and get no blimp/clock "
                           "sample per step; false: every node follows blimp/clock (the same flight, slower)"),
    },
    "recording": {
        "enabled": Key(bool, True),
        "viewer": Key(str, "", doc="gRPC URL of a Rerun viewer to stream to, e.g. rerun+http://127.0.0.1:9876/proxy"),
        "merge": Key(bool, True, doc="merge the per-process .rrd files into recording.rrd at stop"),
        "samples": Key(list, list(SAMPLE_OUTPUTS[:9]),
                       item=str, choices=SAMPLE_OUTPUTS,
                       doc="outputs whose every sample is also written to <run>/samples/ (blimp replay reads "
                       "pose, the commands and failsafe; blimp report state, setpoint, the commands, motors, "
                       "failsafe and battery); [] for none"),
        "scalar_rate": Key(float, 100.0, lo=0.0, hi=10000.0, doc="Hz: scalars recorded at most this often per "
                           "series (0: every sample); the thesis figures need no more than the 100 Hz loop"),
        "live_rate": Key(float, 5.0, lo=0.0, hi=10000.0, doc="Hz: scalars and poses streamed to the viewer "
                         "(--viewer, --web) at most this often per series (0: as recorded; the file keeps "
                         "scalar_rate); a software-rendered web viewer keeps within a second at 5 (bench/web_view.py)"),
    },
    "launcher": {
        "backoff_initial": Key(float, 0.5, lo=0.0, hi=60.0, doc="s before the first restart"),
        "backoff_max": Key(float, 8.0, lo=0.0, hi=600.0, doc="s, cap of the doubling backoff"),
        "max_restarts": Key(int, 5, lo=0, hi=1000, doc="restarts of one process before it failed for good"),
        "stable_after": Key(float, 10.0, lo=0.0, doc="s of running that reset the backoff and the count"),
        "stop_timeout": Key(float, 5.0, lo=0.1, hi=120.0, doc="s between SIGTERM and SIGKILL at stop"),
    },
    "vehicle": {
        "model": Key(str, "v2", choices=("prototype", "v2"), doc="the parameter sets of blimp_core/models/params.py"),
        "params_file": Key(str, "", doc="the controllers' models: TOML of identified values ([altitude], "
                           "[planar], from blimp identify) on top of the model; relative to the deployment "
                           "file's folder (to the working directory when given with --set)"),
        "sensing": Key(str, "mocap", choices=("mocap", "ultrasonic"), doc="what measures the blimp: the mocap's "
                       "pose, or (the prototype, thesis chapter 3) the board's downward range sensor in its "
                       "telemetry: altitude only, no Q, the planar motors zero"),
    },
    "flight": {
        "volume_min": Key(list, [-3.0, -3.0, 0.0], item=float, doc="room corner (x, y, z), m", length=3),
        "volume_max": Key(list, [3.0, 3.0, 3.5], item=float, doc="opposite corner, m", length=3),
        "margin": Key(float, 0.3, lo=0.0, hi=5.0, doc="m kept clear of walls, floor and ceiling"),
        "land_speed": Key(float, 0.1, lo=0.01, hi=1.0, doc="m/s of a landing's descent (the operator's, the "
                          "gamepad's, the fence's, the battery's)"),
        "touchdown": Key(float, 0.0, lo=0.0, hi=2.0, doc="m above volume_min's z at which the measured body "
                         "centre rests on the floor (the simulated plant: 0; a V2: its half-height and gondola, "
                         "~0.4); a landing also ends where the blimp stops descending"),
    },
    "fence": {  # blimp_core/gnc/fence.py, acted on by the sequencer (blimp_core/gnc/guard.py)
        "enabled": Key(bool, True, doc="the hull kept inside the room's walls and ceiling"),
        "polygon": Key(list, [], doc="[[x, y], ...] m: the walls as one convex polygon (either order); empty: "
                       "the [flight] volume's box; the ceiling is volume_max's z"),
        "hull": Key(list, [], item=float, doc="[a, b] m: the hull's semi-axes along and across the heading; "
                    "empty: the vehicle model's (the V2: 0.525, 0.312; the prototype has none: its point alone)"),
        "hard_margin": Key(float, 0.15, lo=0.0, hi=5.0, doc="m: a hull this far beyond the soft fence (the walls) "
                           "is at the hard fence: hard_action, latched until the operator re-arms"),
        "hard_action": Key(str, "land", choices=("land", "zero"), doc="at the hard fence: land inside the "
                           "fence, or motors zero (the blimp floats)"),
        "lookahead": Key(float, 1.5, lo=0.0, hi=10.0, doc="s: while the gamepad flies, the return inside takes "
                         "over when the hull would be beyond the soft fence within this at its present velocity"),
    },
    "sim": {
        "plant": Key(str, "6dof", choices=("6dof", "nominal", "altitude"), doc="the 6-DOF model, the nominal "
                     "models, or the altitude model (3.1) alone, with its delay (the prototype)"),
        "plant_params": Key(str, "", doc="the simulated blimp: TOML of [physical] (the 6-DOF plant's set, "
                            "blimp_core/models/params.py BlimpPhysical) and [altitude], [planar] (plant = \"nominal\") "
                            "on top of the vehicle's model; not what the controllers use ([vehicle] "
                            "params_file); relative as params_file"),
        "altitude_plant": Key(str, "prototype-real", choices=("prototype", "prototype-real", "v2"),
                              doc="plant = \"altitude\": the parameter set the simulated blimp has (3.5.1's "
                              "\"real system\" by default)"),
        "delay": Key(list, [0.6, 0.2, 1.0], item=float, doc="plant = \"altitude\": tau(t) = mean + amplitude "
                     "sin(omega t), s (3.5.1)"),
        "ultrasonic_lost": Key(list, [], doc="[[start, duration], ...] simulated s: the range sensor's pulse "
                               "never comes (the board reports each reading lost)"),
        "telemetry_outages": Key(list, [], doc="[[start, duration], ...] simulated s: the board's reports are "
                                 "lost on the radio (the prototype: no altitude comes)"),
        "ultrasonic_out_of_range": Key(list, [], doc="[[start, duration], ...] simulated s: the range sensor "
                                       "finds no echo and reads its limit, 255 inches"),
        "rate": Key(float, 100.0, lo=1.0, hi=1000.0, doc="Hz: plant steps and mocap frames"),
        "clock_rate": Key(float, 100.0, lo=1.0, hi=1000.0, doc="Hz at most of blimp/clock: the nodes' timers "
                          "need no finer time, and each tick costs every node a message"),
        "lockstep": Key(bool, True, doc="step k+1 only when the radio frame answering pose k has come"),
        "step_timeout": Key(float, 2.0, lo=0.01, hi=60.0, doc="wall s to wait for that frame (counted; the first step "
                             "waits up to a minute: the chain's subscriptions may be routed late at start-up)"),
        "resend_after": Key(float, 0.25, lo=0.001, hi=60.0, doc="wall s without that frame before the step's "
                            "pose is sent again (a node whose subscription was not yet routed missed it; the "
                            "chain answers a repeat as before, so the run stays deterministic)"),
        "speed": Key(float, 1.0, lo=0.01, hi=100.0, doc="free-running: simulated s per wall s"),
        "loop_delay": Key(float, 0.0, lo=0.0, hi=0.2, doc="lockstep: s from a pose to the step its command drives "
                          "the motors (the V2's OptiTrack-radio loop: 0.03, thesis 3.5 and Figure 5.10), a whole "
                          "number of steps; the simulator runs that many steps ahead while the chain works "
                          "(pipelined, still deterministic); 0: strict lockstep"),
        "pace": Key(float, 0.0, lo=0.0, hi=100.0, doc="lockstep: at most this many simulated s per wall s (0: as "
                    "fast as the chain answers); the same flight, only slower (blimp sim --web: 1, watched live)"),
        "duration": Key(float, 300.0, lo=0.1, doc="simulated s; the run fails if a mission is not done by then"),
        "start": Key(list, [0.0, 0.0, 1.5, 0.0], item=float, doc="x, y, z, yaw of each vehicle at rest", length=4),
        "spacing": Key(float, 2.0, lo=0.0, doc="m between vehicles' starts along y"),
        "mocap_noise": Key(float, 0.001, lo=0.0, hi=0.1, doc="m (and rad) of white noise on the poses"),
        "seed": Key(int, 0, lo=0),
        "link_timeout": Key(float, 0.3, lo=0.01, hi=10.0, doc="firmware: s without a valid frame -> motors 0"),
        "mocap": Key(str, "zenoh", choices=("zenoh", "natnet"), doc="how the poses leave the simulator: on "
                     "blimp/<v>/sim/mocap, or as NatNet frames from an emulated Motive at [mocap_bridge] "
                     "server:command_port"),
        "radio": Key(str, "zenoh", choices=("zenoh", "serial"), doc="how frames reach the simulated board: on "
                     "blimp/<v>/radio/frame, or through an emulated XBee on a pty linked at [radio_bridge] serial_port"),
        "serial_outages": Key(list, [], doc="[[start, duration], ...] simulated s: the serial link is pulled"),
        "natnet_version": Key(str, "4.1", choices=("3.0", "3.1", "4.0", "4.1", "4.2"), doc="what the emulated "
                              "Motive ([sim] mocap = \"natnet\") streams (Motive 3.x: 4.1; Motive 2.x: 3.1)"),
        "natnet_restarts": Key(list, [], item=float, doc="simulated s at which the emulated Motive restarts its "
                               "clock from 0 (as a restarted Motive does; use [mocap_bridge] stamps = \"local\")"),
        "mocap_dropouts": Key(list, [], doc="[[start, duration], ...] simulated s: the body is not tracked"),
        "radio_outages": Key(list, [], doc="[[start, duration], ...] simulated s: no frame reaches the board"),
        "latency_spikes": Key(list, [], doc="[[start, duration, delay], ...] simulated s: the mocap frames "
                              "captured in the window arrive `delay` s late (in order)"),
        "frame_corruption": Key(float, 0.0, lo=0.0, hi=1.0, doc="share of radio frames with 1-3 bits flipped"),
        "frame_loss": Key(float, 0.0, lo=0.0, hi=1.0, doc="share of radio frames lost on the way to the board"),
        "telemetry": Key(bool, True, doc="over the emulated serial link: the board's firmware core answers each "
                         "accepted frame with a telemetry frame (firmware/PROTOCOL.md)"),
        "board_xbee": Key(str, "digimesh", choices=("digimesh", "802.15.4", "802.15.4-16", "transparent"),
                          doc="what the blimp's XBee hands the board's UART: a 0x90 receive packet (DigiMesh, "
                          "Zigbee, XBee3), an 802.15.4 0x80 (64-bit source) or 0x81 (16-bit source), or the "
                          "payload's own envelope in transparent mode (AP = 0)"),
        "host_xbee": Key(str, "digimesh", choices=("digimesh", "802.15.4"), doc="the host's emulated XBee on "
                         "the pty ([sim] radio = \"serial\"): a Series 1 module with DigiMesh firmware (0x10 frames) "
                         "or the legacy 802.15.4 firmware (0x00/0x89/0x80; it drops 0x10), answering HV/VR so"),
        "board_api_mode": Key(int, 1, lo=1, hi=2, doc="the blimp's XBee's API mode (AP): 2 escapes (not in "
                              "transparent mode)"),
        "outlier_rate": Key(float, 0.0, lo=0.0, hi=1.0, doc="share of mocap frames displaced (false detections)"),
        "outlier_distance": Key(float, 0.5, lo=0.0, hi=10.0, doc="m, how far a false detection is displaced"),
        "disturbance": Key(dict, {}, doc="channels of blimp_core/models/disturbances.py, for every vehicle"),
        "battery": Key(dict, {}, doc="the simulated pack (blimp_core/models/battery.py): {capacity = Ah, charge "
                       "= 0..1, cells, resistance = ohm, idle = A, motor = A at full duty}; its voltage sags "
                       "and the thrust falls with it, and the board reports it; {}: an ideal supply, no battery"),
    },
    "mocap_bridge": {
        "source": Key(str, "sim", choices=("sim", "natnet"), doc="sim: the simulator's blimp/<v>/sim/mocap; "
                      "natnet: an OptiTrack Motive server (or the simulator's NatNet emulator)"),
        "max_speed": Key(float, 5.0, lo=0.1, doc="m/s: a pose implying more is a false detection"),
        "max_acceleration": Key(float, 5.0, lo=0.01, doc="m/s^2: widens the gate with the time since the last pose"),
        "gate_distance": Key(float, 0.1, lo=0.001, hi=10.0, doc="m from the constant-velocity prediction"),
        "dropout_timeout": Key(float, 0.5, lo=0.01, hi=60.0, doc="s without an accepted pose: the track is lost"),
        "server": Key(str, "127.0.0.1", doc="Motive host (IP literal); empty: discover it by broadcast"),
        "command_port": Key(int, 1510, lo=1, hi=65535, doc="Motive's command port"),
        "multicast": Key(bool, False, doc="Motive streams multicast (group and data port come from it)"),
        "interface": Key(str, "0.0.0.0", doc="local address to receive on (multicast: the joining interface)"),
        "discovery_address": Key(str, "255.255.255.255", doc="where the discovery CONNECT is broadcast"),
        "rigid_body": Key(dict, {}, doc="vehicle -> rigid body id or name in Motive; default: the vehicle's "
                          "place in [deployment] vehicles, from 1"),
        "up_axis": Key(str, "y", choices=("y", "z"), doc="Motive's streaming up axis (Y-up is its default)"),
        "max_latency": Key(float, 0.1, lo=0.001, hi=10.0, doc="s: a frame stamped longer ago than this is not "
                           "used (published invalid, counted); checked where the stamps are on the node's clock "
                           "(simulated time, or stamps = local)"),
        "natnet_version": Key(str, "", choices=("", "3.0", "3.1", "4.0", "4.1", "4.2"), doc="empty: read the "
                              "version Motive streams (its SERVERINFO); else ask a NatNet 4 Motive for this one "
                              "(\"Bitstream,x.y\", unicast only), as the SDK's clients do"),
        "stamps": Key(str, "auto", choices=("auto", "camera", "local"), doc="camera: Motive's frame time; "
                      "local: that time moved onto this host's clock; auto: camera on simulated time"),
    },
    "estimator": {
        "gains": Key(list, [25.0, 100.0, 25.0], item=float, doc="2nd-order HOMD for the rates (cm-tuned)"),
        "reset_after": Key(float, 0.5, lo=0.01, hi=60.0, doc="s without a measurement: stop predicting, "
                           "restart the filters at the next one"),
    },
    "sequencer": {
        "mission": Key(str, "deploy/missions/waypoints.toml", per_vehicle=True, doc="mission file (or a table of "
                       "them by vehicle: a fleet's processes composed in one share this section)"),
        "autostart": Key(bool, True, doc="start the mission at the first state"),
    },
    "radio_bridge": {
        "transport": Key(str, "sim", choices=("sim", "serial"), doc="sim: frames on blimp/<v>/radio/frame; "
                         "serial: the host's XBee on serial_port"),
        "serial_port": Key(str, "/dev/ttyUSB0", per_vehicle=True, doc="the host XBee's serial device (or a table "
                           "by vehicle: blimps through one port share one host XBee, their radio bridges composed "
                           "in one process); a relative path is taken in the run directory (the simulator's "
                           "emulated XBee links its pty there)"),
        "baud": Key(int, 115200, choices=(9600, 19200, 38400, 57600, 115200, 230400), doc="the XBee's BD rate"),
        "failsafe_period": Key(float, 0.05, lo=0.005, hi=1.0, doc="s between the disarmed frames the failsafe "
                               "sends while no command pair comes"),
        "dest64": Key(str, "000000000000FFFF", per_vehicle=True, doc="64-bit address of the blimp's XBee (16 hex "
                      "digits: SH+SL printed on it), or a table of them by vehicle (a fleet: v1 = \"...\", v2 = ...)"),
        "api_mode": Key(int, 1, lo=0, hi=2, doc="the host XBee's AP: 1 API, 2 API with escapes, 0 transparent "
                        "(the module passes bytes: no AT queries, no transmit statuses; commands in the payload's "
                        "envelope, firmware/PROTOCOL.md)"),
        "key_file": Key(str, "", per_vehicle=True, doc="this blimp's radio key file (32 hex digits; blimp radio "
                        "provision writes one; a fleet: a table of them by vehicle, each blimp its own key), "
                        "relative to the deployment file's folder: every command then carries a SipHash-2-4 MAC "
                        "and a counter of a session the board opened (firmware/PROTOCOL.md 3.2); empty: open, "
                        "unauthenticated frames (anyone on the channel can command the blimp)"),
        "ultrasonic_offset": Key(float, 0.0, lo=-10.0, hi=10.0, doc="m from the range sensor up to the point "
                                 "whose altitude is flown ([vehicle] sensing = \"ultrasonic\")"),
        "family": Key(str, "auto", choices=("auto", "digimesh", "802.15.4"), doc="the host XBee's frame set: "
                      "digimesh = 0x10/0x8B/0x90 (DigiMesh, Zigbee, S2C, every XBee3 firmware), 802.15.4 = "
                      "0x00/0x89/0x80 (the legacy Series 1 802.15.4 firmware, which drops 0x10); auto: from the "
                      "module's HV and VR at start (in transparent mode it cannot be asked: digimesh)"),
    },
    "controllers": {
        "rate": Key(float, 100.0, lo=1.0, hi=1000.0, doc="Hz: the period the chains are discretised for"),
        "altitude_K": Key(list, [], item=float, doc="K_z per m, per m/s (blimp gains prints them); empty: "
                          "the vehicle's default (prototype: thesis (3.36); v2: blimp_core/gnc/flight.py)"),
        "altitude_L": Key(list, [], item=float, doc="filter gain L of (3.25); empty: thesis (3.30)"),
        "altitude_disturbance_scale": Key(float, 0.0, lo=0.0, hi=10.0, doc="f: the d_z differentiator on e_1 "
                                          "(3.27) takes the gains k_i f^i, f times as fast; 0: chosen from "
                                          "altitude_noise and rate (flight.disturbance_scale_for, docs/thesis.md: "
                                          "noise-aware altitude)"),
        "altitude_noise": Key(float, 0.0, lo=0.0, hi=1.0, doc="m rms, the altitude measurement's noise; 0: "
                              "[vehicle] sensing's (mocap 1 mm, ultrasonic the EZ1's inch: 7.3 mm)"),
        "altitude_window": Key(float, 6.0, lo=0.5, hi=120.0, doc="s, the window of the d_z polynomial (3.5.1)"),
        "altitude_feedforward": Key(bool, True, doc="the set point's rate and acceleration through the nominal "
                                    "model (altitude.reference_command); false for a blimp flown on models far "
                                    "from its own (not yet identified), whose chain they would excite"),
        "planar_Kp": Key(float, 0.1, lo=0.0, doc="K_p of (4.18)"),
        "planar_Kd": Key(float, 0.7, lo=0.0, doc="K_d of (4.18)"),
    },
    "battery": {  # blimp_core/gnc/battery.py, run by the radio bridge on the board's telemetry
        "cells": Key(int, 0, lo=0, hi=12, doc="cells in series; 0: the vehicle's (the V2's 2S, the Fio's 1S)"),
        "low": Key(float, 3.5, lo=2.5, hi=4.5, doc="V per cell, filtered, under load: below it for hold s, "
                   "the blimp lands (the operator may take over again)"),
        "critical": Key(float, 3.3, lo=2.5, hi=4.5, doc="V per cell: below it for hold s, the blimp lands and "
                        "takes no request but a landing, an abort or an estop"),
        "hold": Key(float, 3.0, lo=0.0, hi=60.0, doc="s a threshold must hold before its level acts"),
        "filter": Key(float, 1.0, lo=0.01, hi=60.0, doc="s, the time constant of the voltage's low-pass"),
    },
    "failsafe": {  # blimp_core/gnc/failsafe.py: the state machine, run by the radio bridge
        "mocap_timeout": Key(float, 0.25, lo=0.0, hi=10.0, doc="s: commands from a pose older than this (the "
                             "estimator coasted) trigger mocap_stale; the controllers restart their chains then"),
        "estimator_timeout": Key(float, 0.2, lo=0.01, hi=10.0, doc="s without a state: estimator_stale"),
        "command_timeout": Key(float, 0.2, lo=0.01, hi=10.0, doc="s without a command pair: command_stale"),
        "hold_time": Key(float, 0.1, lo=0.0, hi=5.0, doc="s the last good command is held after a trigger, "
                         "then motors zero; 0: zero at once"),
        "latch": Key(bool, False, doc="true: after a failsafe the motors stay zero until the operator re-arms "
                     "(blimp mission arm); false: flight resumes when every trigger has cleared"),
        "required": Key(list, [], item=str, doc="processes whose death (liveliness lost) triggers node_lost; "
                        "empty: every process of the vehicle but the router, the simulator and the radio bridge"),
    },
    "teleop": {  # apps/teleop.py, blimp_core/hw/joystick.py, blimp_core/gnc/teleop.py
        "device": Key(str, "/dev/input/js0", doc="the gamepad's joystick device (blimp doctor lists them); "
                      "ignored with a script"),
        "script": Key(list, [], doc="a scripted gamepad by simulated time: [[t, \"axis\", number, -1..1], "
                      "[t, \"button\", number, 0|1], [t, \"unplug\"], ...], fed through the device reader "
                      "in the kernel's records (simulation: a takeover flight, deterministic)"),
        "layout": Key(str, "xbox", choices=("xbox", "ps4"), doc="the pad's axes and buttons as joydev numbers "
                      "them (Mode 2: left stick climb and yaw, right stick ahead; Y/triangle land, B/circle "
                      "estop, X/square manual, Start/Options back to the mission)"),
        **{f"{name}_axis": Key(int, -1, lo=-1, hi=255, doc=f"joydev axis of the {name} stick; -1: the layout's")
           for name in ("throttle", "yaw", "surge")},
        **{f"{name}_button": Key(int, -1, lo=-1, hi=255, doc=f"joydev button that does {name}; -1: the layout's")
           for name in ("manual", "handback", "land", "estop")},
        "dead_zone": Key(float, 0.1, lo=0.0, hi=0.5, doc="of full stick: nothing inside it; past it a stick takes over"),
        "expo": Key(float, 0.3, lo=0.0, hi=1.0, doc="0: linear; 1: cubic (fine near the centre)"),
        "climb": Key(float, 0.2, lo=0.01, hi=1.0, doc="m/s of z_ref at full stick (assisted)"),
        "surge": Key(float, 0.2, lo=0.01, hi=1.0, doc="m/s ahead at full stick (assisted)"),
        "yaw_rate": Key(float, 0.5, lo=0.05, hi=3.0, doc="rad/s at full stick (assisted)"),
        "manual_share": Key(float, 0.6, lo=0.05, hi=1.0, doc="of u_max at full stick (manual)"),
    },
    "experiment": {  # blimp_core/analysis/experiments.py; `blimp experiment KIND` sets kind and runs apps/experiment.py
        "kind": Key(str, "altitude-steps", choices=("altitude-steps", "forward", "spin")),
        "values": Key(list, [], item=float, doc="the commands of the constant runs (N, u or v); empty: the "
                      "experiment's own (scaled to the vehicle's u_max)"),
        "home": Key(list, [0.05, 0.0, 1.7], item=float, doc="point Q (s, r, z) each run starts from, m"),
        "heading": Key(float, 0.0, lo=-4.0, hi=4.0, doc="rad: the yaw each run starts with (forward runs go along it)"),
        "settle": Key(float, 8.0, lo=0.0, hi=120.0, doc="s held still at home before each run"),
    },
    "demo_source": {
        "rate_hz": Key(float, 50.0, lo=0.1, hi=10000.0),
        "duration": Key(float, 0.0, lo=0.0, doc="s of samples before the source exits 0; 0: forever"),
        "sim_speed": Key(float, 10.0, lo=0.1, hi=1e4, doc="in time.mode=sim: simulated s per wall s"),
    },
    "demo_echo": {},
}

# The processes a deployment can run, each the module apps.<app> (run as `python -m apps.<app>`).
# Named here, not found by importing apps: the library never depends on the processes built on it
# (tests/test_layout.py holds this list to the modules of apps/).
APPS = ("router", "plant_sim", "mocap_bridge", "estimator", "sequencer", "altitude_controller", "planar_controller",
        "radio_bridge", "experiment", "teleop", "demo_source", "demo_echo", "compose")
COMPOSABLE = ("mocap_bridge", "estimator", "sequencer", "altitude_controller", "planar_controller", "radio_bridge",
              "experiment", "teleop")

PROCESS_KEYS: dict[str, Key] = {
    "app": Key(str, doc="module apps.<app> that runs this process", choices=APPS),
    "vehicle": Key(str, "", doc="the vehicle this process serves; empty: the first vehicle"),
    "required": Key(bool, True, doc="failing for good stops the whole deployment"),
    "restart": Key(bool, True, doc="restart with backoff when it dies"),
    "main": Key(bool, False, doc="when it exits 0, the deployment has done its job and stops"),
    "enabled": Key(bool, True, doc="false: not part of this deployment (blimp experiment disables the sequencer "
                   "and the controllers this way)"),
    "host": Key(str, "", doc="the machine it runs on when the deployment spans several: `blimp launch F "
                "--host NAME` starts only the processes of NAME (deploy/multihost.toml)"),
    "args": Key(list, [], item=str, doc="extra command-line arguments"),
    "nodes": Key(list, [], item=str, doc="app = \"compose\": the processes of this file it runs, in one process on "
                 "one Zenoh session, their samples to each other delivered in-process (each still on Zenoh for "
                 "whoever else subscribes); the launcher starts this one instead of them"),
}


def vehicle_value(sections, section: str, key: str, vehicle: str) -> str:
    """A per-vehicle key's value for one vehicle (the string for every vehicle, or the vehicle's of its table)."""
    value = sections[section][key]
    return value[vehicle] if isinstance(value, dict) else value


ULTRASONIC_RATE = 10.0  # Hz: the board ranges every 100 ms (firmware/avr/main.c), the thesis's rate


def loop_delay_steps(sim: dict[str, Any]) -> int:
    """[sim] loop_delay in steps of the simulator."""
    return round(sim["loop_delay"] * sim["rate"])

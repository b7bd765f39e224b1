"""What a run's recording shows: the layout's panels, each one quantity in one unit;
the live view's stream thinned to its own rate while the file keeps every scalar."""

from __future__ import annotations

import rerun.blueprint as rrb

from blimp_core.bus.recording import Recorder, blueprint

# every series the apps record, by the panel that shows it (the units of the panel's name)
SERIES = {
    "z, z_ref, true z (m)": {"altitude/z", "altitude/z_ref", "truth/z"},
    "Q: s, s_ref, r, r_ref (m)": {"planar/s", "planar/s_ref", "planar/r", "planar/r_ref"},
    "u_z (command units)": {"altitude/u_z"},
    "u, v (command units)": {"planar/u", "planar/v_spin"},
    "motors M1-M4 (command units)": {"motors/**"},
    "d_z_hat (command units, (3.27))": {"altitude/d_z_hat"},
    "d_s_hat, d_r_hat (m/s²)": {"planar/d_s_hat", "planar/d_r_hat"},
    "yaw psi, true psi (rad)": {"yaw/psi", "truth/psi"},
    "true x, y (m)": {"truth/x", "truth/y"},
}


def views(container) -> list:
    out = []
    for item in container.contents:
        out += views(item) if isinstance(item, rrb.Container) else [item]
    return out


def test_each_time_series_panel_shows_one_quantity_in_its_unit():
    """The z panel put u_z and d_z_hat (hundreds of command units) on z's axis (metres),
    so z and z_ref were flat lines."""
    for vehicles in (["v1"], ["v1", "v2"]):
        for v in vehicles:
            shown = {view.name.removeprefix(f"{v}: "): {c.removeprefix(f"/{v}/") for c in view.contents}
                     for view in views(blueprint(vehicles).root_container)
                     if isinstance(view, rrb.TimeSeriesView) and view.name.startswith(f"{v}: ")}
            assert shown == SERIES, shown
    (space,) = [view for view in views(blueprint(["v1"]).root_container) if isinstance(view, rrb.Spatial3DView)]
    assert set(space.contents) == {"/v1/truth/**", "/v1/estimate/**", "/v1/mission/**"}
    (text,) = [view for view in views(blueprint(["v1"]).root_container) if isinstance(view, rrb.TextLogView)]
    assert set(text.contents) == {"/v1/failsafe", "/v1/mode"}  # the failsafe's and the near-point logic's modes


def test_the_live_stream_is_thinned_and_the_file_is_not(tmp_path):
    """With a viewer, scalars go to the file at scalar_rate and to the live view at live_rate: the
    web viewer fell ever further behind at 100 Hz."""
    import rerun as rr

    from conftest import free_port

    server = rr.RecordingStream("viewer-stand-in")  # a real gRPC server for the live sink to reach
    url = rr.serve_grpc(grpc_port=free_port(), recording=server)
    recorder = Recorder("probe", "v1", tmp_path, "rec", viewer_url=url, scalar_rate=100.0, live_rate=10.0)
    try:
        counts = {"file": 0, "live": 0}
        for k in range(200):  # 2 s of a 100 Hz loop
            for stream in recorder._streams(("altitude/z",), 0.01 * k, recorder.scalar_period):
                counts["file" if stream is recorder.stream else "live"] += 1
        assert counts == {"file": 200, "live": 20}
    finally:
        recorder.close()
    alone = Recorder("probe2", "v1", tmp_path, "rec", scalar_rate=100.0, live_rate=10.0)
    try:
        assert alone.live is None and len(alone._streams(("x",), 0.0, alone.scalar_period)) == 1
    finally:
        alone.close()


def test_a_killed_processs_recording_is_said_cut_and_still_merged(tmp_path):
    """A process killed by SIGKILL leaves its .rrd without a footer: recover() says so and merges what
    it holds (up to its last whole message) beside the whole ones."""
    import json

    import rerun as rr

    from apps.cli.recover import cut_recordings, recover
    from blimp_core.bus.recording import entity_paths

    for node in ("whole", "killed"):
        rec = Recorder(node, "v1", tmp_path, "rec", scalar_rate=0.0)
        for k in range(2000):
            rec.scalars(0.01 * k, **{f"{node}/z": float(k)})
            if k % 250 == 249:
                rec.stream.flush()  # as the batcher does every 200 ms of a run: chunk after chunk in the file
        rec.log(0.0, f"{node}/note", rr.TextLog("hello"))
        rec.close()
    (killed,) = (tmp_path / "rrd").glob("killed.*.rrd")
    data = killed.read_bytes()
    killed.write_bytes(data[: len(data) * 2 // 3])  # as a SIGKILL leaves it: cut mid-stream, no footer
    assert cut_recordings(tmp_path) == [killed.name]
    (tmp_path / "launch.json").write_text(json.dumps({"command": "launch"}))  # not a blimp sim: no summary expected
    said = recover(tmp_path)
    assert said == [f"merged the 2 per-process recordings into {tmp_path / 'recording.rrd'}; cut short (killed), "
                    f"read up to their last whole message: {killed.name}"]
    assert {"/v1/whole/z", "/v1/killed/z"} <= entity_paths(tmp_path / "recording.rrd")
    assert recover(tmp_path) == []  # whole now


def test_a_csv_cut_short_is_read_up_to_its_last_whole_row(tmp_path):
    from blimp_core.bus.rundir import read_truth, whole_rows

    path = tmp_path / "truth.csv"
    path.write_text("t,x,y,z,psi,m1\n0.0,1,2,3,0.1,0\n0.01,1,2,3,0.1,0\n0.02,1,2")
    rows, cut = whole_rows(path)
    assert len(rows) == 2 and cut == len("0.02,1,2")
    assert read_truth(path)["t"] == [0.0, 0.01]
    path.write_text("t,x,y,z,psi,m1\n0.0,1,2,3,0.1,0\n")
    assert whole_rows(path) == ([{"t": "0.0", "x": "1", "y": "2", "z": "3", "psi": "0.1", "m1": "0"}], 0)

"""What a run's recording shows (issue 19, item 4): the layout's panels, each one quantity in one unit;
the live view's stream thinned to its own rate while the file keeps every scalar."""

from __future__ import annotations

import rerun.blueprint as rrb

from blimp_core.recording import Recorder, blueprint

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
    """Issue 19: the z panel put u_z and d_z_hat (hundreds of command units) on z's axis (metres),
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

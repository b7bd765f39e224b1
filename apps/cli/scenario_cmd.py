"""`blimp scenario`: a thesis simulation (or a scenario file) flown in-process, its CSV and plot."""

from __future__ import annotations

from apps.cli.common import CliError


def print_push_sweep(spec, results) -> int:
    print(f"{spec.name}: {spec.push:g} N for {spec.push_duration:g} s at {spec.push_time:g} s, from {len(results)} directions")
    print("  degrees   peak (cm)   back within 10 cm after (s)   heading excursion (rad)")
    for r in results:
        print(f"  {r.degrees:7.1f}   {100 * r.peak:9.1f}   {r.back_after:27.1f}   {r.heading_excursion:23.2f}")
    print(f"  worst     {100 * max(r.peak for r in results):9.1f}   {max(r.back_after for r in results):27.1f}   "
          f"{max(r.heading_excursion for r in results):23.2f}")
    return 0


def cmd_scenario(args) -> int:
    from dataclasses import replace

    from apps.cli import inprocess
    from blimp_core.analysis import scenario_files, scenarios

    if args.paths:
        from apps.cli.parallel import in_parallel
        from blimp_core.analysis import paths

        results = in_parallel(paths.fly_path, [(case,) for case in paths.comparison_cases()])
        print(paths.comparison_table(results))
        return 0
    try:
        if args.file:
            spec = scenario_files.load_scenario_file(args.file)
        elif args.name in scenario_files.NAMED:
            spec = scenario_files.NAMED[args.name]
        else:  # no name ran altitude-1 without saying so
            known = ", ".join(scenario_files.NAMED)
            what = f"unknown scenario {args.name!r}" if args.name else "which scenario?"
            raise CliError(f"{what} (known: {known}; or --file SCENARIO.toml)")
        if args.no_compensation:
            if not hasattr(spec, "compensation"):
                raise CliError(f"--no-compensation does not apply to {spec.name}")
            spec = replace(spec, compensation=False)
        if isinstance(spec, scenario_files.FlightScenario) and spec.push_directions:
            return print_push_sweep(spec, inprocess.push_sweep(spec))
        rows, columns = inprocess.run_scenario(spec)
        if args.csv:
            scenarios.write_csv(rows, args.csv, columns)
        if args.plot:
            plot = scenarios.plot_altitude if isinstance(spec, scenarios.AltitudeScenario) else scenarios.plot_planar
            comp = getattr(spec, "compensation", True)
            plot(rows, args.plot, f"{spec.name} ({'with' if comp else 'without'} disturbance compensation)")
    except (scenarios.ScenarioError, ValueError) as err:
        raise CliError(str(err)) from None
    if isinstance(spec, scenario_files.FlightScenario):
        reached = sorted({int(r["waypoint"]) for r in rows if r["waypoint"] >= 0})
        print(f"{spec.name}: {rows[-1]['t']:.1f} s simulated; waypoints visited {[i + 1 for i in reached]}")
    elif isinstance(spec, scenarios.PlanarScenario):
        print(f"{spec.name}: {len(rows)} steps, {rows[-1]['t']:.0f} s; max Q error over the last 50 s: "
              f"{100 * scenarios.settled_error(spec, rows):.2f} cm")
    else:
        worst = scenarios.settled_error(spec, rows)
        print(f"{spec.name}: {len(rows)} steps, {rows[-1]['t']:.0f} s; max |z - z_ref| over the last 50 s: "
              f"{100 * worst:.2f} cm; final d_z_hat {rows[-1]['d_z_hat']:.2f} (true {rows[-1]['d_z']:.2f})")
    for what, path in (("csv", args.csv), ("plot", args.plot)):
        if path:
            print(f"{what}: {path}")
    return 0

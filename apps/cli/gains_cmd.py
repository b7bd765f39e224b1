"""`blimp gains`: the LMI gain synthesis of thesis 3.4 for a vehicle's altitude model or an identified
one, checked, the controller's decay by the stated rule (gnc.gains.choose_controller_decay) unless given,
and written into the identified model's file."""

from __future__ import annotations

from apps.cli.common import CliError


def cmd_gains(args) -> int:
    from blimp_core.gnc import gains
    from blimp_core.models import params

    model = params.ALTITUDE_SETS[args.vehicle]
    if args.params:  # the identified model (thesis 3.4 after 2.6): its gains go into its file
        try:
            loaded = params.load_param_file(args.params)
        except params.ParamError as err:
            raise CliError(str(err)) from None
        if "altitude" not in loaded:
            raise CliError(f"{args.params}: no [altitude] table to synthesise for (blimp identify altitude ... -o "
                  f"{args.params} writes one)")
        model = loaded["altitude"]
    try:
        filt = gains.synthesize_filter_gain(model, decay=args.filter_decay)
        if args.controller_decay is None:
            choice = gains.choose_controller_decay(model)
            decay, ctrl, why = choice.decay, choice.result, choice.describe()
        else:
            decay = args.controller_decay
            ctrl = gains.synthesize_controller_gain(model, decay=decay)
            why = (f"decay {decay:g} 1/s as given: a {gains.STEP:g} m step of the reference asks "
                   f"{gains.step_peak_command(model, ctrl.gain):.0f} of u_max {model.u_max}")
    except RuntimeError as err:
        raise CliError(str(err), 1) from None
    print(f"altitude gains for {args.params or args.vehicle} (cm units, as in the thesis)")
    print(gains.format_result(f"filter L, LMI (3.29) with decay {args.filter_decay}", filt, ""))
    print(gains.format_result(f"controller K_z, LMI (3.35) with decay {decay:g}", ctrl, "per cm"))
    print(f"  {why}")
    print(f"  K_z in SI: [{ctrl.gain[0] * 100:.4g}, {ctrl.gain[1] * 100:.4g}] per m, per m/s")
    checks = [filt, ctrl]
    if args.vehicle == "prototype" and not args.params:  # the thesis's printed gains are the prototype's
        thesis_f = gains.check_filter(model, *gains.THESIS_FILTER)
        thesis_c = gains.check_controller(model, *gains.THESIS_CONTROLLER)
        print(gains.format_result("thesis (3.30)", thesis_f, ""))
        print(gains.format_result("thesis (3.36)", thesis_c, "per cm"))
        checks += [thesis_f, thesis_c]
    if not all(c.holds for c in checks):
        return 1
    if args.params:
        from pathlib import Path

        from apps.cli.identify_cmd import IdentifyError, write_params

        table = {"altitude_K": [round(k * gains.CM_PER_M, 6) for k in ctrl.gain], "altitude_L": [round(v, 6) for v in filt.gain],
                 "filter_decay": args.filter_decay, "controller_decay": decay}
        try:
            write_params(Path(args.params), {"gains": table})
        except IdentifyError as err:
            raise CliError(str(err), 1) from None
        print(f"written: [gains] in {args.params} (the controllers fly them with [vehicle] params_file = that file)")
    return 0

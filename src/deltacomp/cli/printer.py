"""``deltacomp printer``: a Delta 3D printer's probe output to a calibrated robot, the
identifiability report, the firmware's new configuration and the bed's height error before and
after (:mod:`deltacomp.printer`), written atomically into one folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import examples, number

FIRMWARES = ("klipper", "marlin", "rrf")


#: What each output file is (summary.txt's last lines and calibration.json's "files").
FILE_TEXTS = {
    "robot.toml": "the fitted printer in the bed's frame (the fitted bed is z = 0: its height and tilt "
    "folded into the endstops, tower tilts and tool offset); for `deltacomp gcode --robot robot.toml "
    "--controller CURRENT` (a program compensated for the printer while the firmware keeps its "
    "current configuration) and the other point-file commands; not a firmware configuration",
    "config": "the firmware's new configuration lines (the current ones changed as little as a flat "
    "first layer needs): install these and print programs as they are",
    "height_error.csv": "x_mm, y_mm: a grid over the probed disc (printer frame); before_mm, after_mm: "
    "the nozzle's height above the fitted bed where the firmware commands z = 0 with the current "
    "and with the new configuration (on the fitted printer)",
    "probe_points.csv": "line: of the probe file; x_printed_mm..z_printed_mm: the trigger as the "
    "firmware printed it; x_mm..z_mm: the commanded nozzle position at the trigger (printer frame); "
    "residual_before_mm, residual_after_mm: its distance from the fitted bed on the current and on "
    "the fitted printer",
}
ROBOT_HEADER = ("# deltacomp printer: the fitted printer in the bed's frame (the fitted bed is z = 0).\n"
                "# For `deltacomp gcode --robot robot.toml --controller CURRENT` and the point-file commands;\n"
                "# the firmware's new configuration is {config} beside it.\n")


class _DefaultName(str):
    """The default of --robot: equal to the name, but told apart from the same name given."""


_DEFAULT_ROBOT = _DefaultName("printer")


def register(sub: argparse._SubParsersAction) -> None:
    from ..robots import BUILTIN_ROBOTS

    p = sub.add_parser(
        "printer",
        help="calibrate a Delta 3D printer from its probe output; new firmware configuration",
        description="Read the probe output a Delta printer's firmware printed (FILE: the console "
        "lines copied as they are; other lines are ignored): Klipper's 'probe at X,Y is z=Z' (PROBE, "
        "DELTA_CALIBRATE, BED_MESH_CALIBRATE), Marlin's 'Bed X: .. Y: .. Z: ..' (G30, G29 V3), "
        "RepRapFirmware's 'Stopped at height Z mm' after the G1/G30 line that moved the head "
        "(G30 S-1), 'Bed equation fits points [x, y, z] ...', or the heightmap.csv of G29; or a CSV "
        "x_mm,y_mm,z_mm (the nozzle "
        "at each trigger). The firmware's current kinematics (--config, its configuration file, or "
        "--robot) turn the heights into carriage positions; deltacomp fits the printer's errors and "
        "the bed plane to them, says what these points can and cannot identify (with standard "
        "errors), writes the firmware's new configuration lines (the current ones changed as "
        "little as a flat first layer needs) and maps the bed's height error before and after. "
        "Into DIR (replaced as a whole if deltacomp made it; nothing is written on error): "
        "summary.txt (also on stdout), calibration.json, robot.toml (the fitted printer in the bed's "
        "frame, for deltacomp gcode --robot), "
        "FIRMWARE_config.cfg|.gcode|.g, height_error.png/.svg, height_error.csv, probe_points.csv. "
        "See docs/printer.md for where to copy each firmware's probe output from.",
        epilog=examples(
            "deltacomp examples --out .",
            "deltacomp printer --probe printer_probe_klipper.txt --firmware klipper --robot printer "
            "--out-dir printer-klipper",
            "deltacomp export klipper --robot printer --out printer.cfg",
            "deltacomp printer --probe printer_probe_klipper.txt --firmware klipper --config printer.cfg "
            "--out-dir printer-from-cfg",
            "deltacomp printer --probe printer_probe_klipper.txt --firmware klipper --robot printer --level-bed "
            "--out-dir printer-level"),
    )
    p.add_argument("--probe", required=True, metavar="FILE", help="the probe output (console text or CSV)")
    p.add_argument("--firmware", required=True, choices=FIRMWARES,
                   help="the printer's firmware: the format of FILE and of the new configuration")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", metavar="CONFIG",
                     help="the firmware's current configuration (Klipper printer.cfg; Marlin M665/M666 "
                     "lines, e.g. M503's output; RepRapFirmware config.g): its delta kinematics")
    src.add_argument("--robot", default=_DEFAULT_ROBOT, metavar="R.toml|NAME",
                     help="a linear-Delta robot file (or built-in name: "
                     f"{', '.join(n for n in sorted(BUILTIN_ROBOTS) if n == 'printer')}) as the firmware's "
                     "current kinematics, when no --config is given; default: printer (the built-in "
                     "printer, delta_radius 140 mm, rods 250 mm, with a warning: give your printer's)")
    p.add_argument("--probe-offset-mm", type=number(unit="mm"), nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("X", "Y", "Z"),
                   help="the probe's offsets as the firmware holds them: Klipper [probe] x_offset "
                   "y_offset z_offset; Marlin M851 X Y Z; RepRapFirmware G31 X Y Z (default 0 0 0: the "
                   "bed is where the probe triggers)")
    p.add_argument("--loss", choices=("linear", "soft_l1", "huber"), default="linear",
                   help="the fit's loss: linear (least squares, default), or a robust one that names "
                   "the triggers far off the others (a missed or double trigger) as outliers and "
                   "leaves them out")
    p.add_argument("--level-bed", action="store_true",
                   help="assume the bed is level (trammed square to the towers, as Klipper's DELTA_CALIBRATE "
                   "assumes): its two tilts are held at 0 and only its height is fitted, which leaves "
                   "two more of few triggers (DELTA_CALIBRATE's 7) to the printer's parameters; a bed "
                   "that is tilted after all is then fitted as endstop and tower errors")
    p.add_argument("--out-dir", default="deltacomp-printer", metavar="DIR",
                   help="output folder (default: deltacomp-printer)")
    p.set_defaults(func=run_printer)


def _controller(args):
    """The firmware's current kinematics, where they came from (words for the report), whether
    they are the built-in default (neither --config nor --robot given) and the configuration's
    text (None without --config)."""
    from ..exceptions import DeltaCompError
    from ..robots import load_robot

    default = args.config is None and isinstance(args.robot, _DefaultName)
    text = None
    if args.config is not None:
        from ..firmware import import_config
        from ..io._read import read_text_file
        from ..exceptions import RobotFileError

        text = read_text_file(args.config, RobotFileError, "configuration")
        robot = import_config(args.firmware, text, str(args.config), family="linear")
        where = f"--config {args.config}"
    else:
        robot = load_robot(str(args.robot))
        where = "the built-in printer (no --config or --robot given)" if default else f"--robot {args.robot}"
    if getattr(robot.family, "name", None) != "linear":
        raise DeltaCompError(f"{where}: a {robot.family.name} robot; deltacomp printer needs the "
                             "printer's linear-Delta kinematics ([robot] family = \"linear\", or the "
                             "firmware's configuration with --config)")
    return robot, where, default, text


def run_printer(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io import OutputFolder, atomic_write_text, write_csv, write_json
    from ..printer import ProbeOffset, plot_height_maps, read_probe_file, run_printer_job, wrap_prose
    from ..reports.figures import save_figure

    # every input read and every result computed before the folder is opened
    offset = ProbeOffset(*args.probe_offset_mm)
    readings = read_probe_file(args.probe, args.firmware, offset)
    controller, where, default, config_text = _controller(args)
    from ..backends import backend
    from ..printer import kinematics_words

    # tens of probe points: the NumPy reference path (the backends agree to 1e-9 mm) runs the
    # job in about a second, while loading the compiled kernels would cost more than that
    with backend("numpy"), np.errstate(all="ignore"):
        result = run_printer_job(readings, controller, args.firmware, loss=args.loss, kinematics_source=where,
                                 current_config=config_text, level_bed=args.level_bed)
    if default:  # a fit through the wrong kinematics looks as good as one through the right ones
        print(f"deltacomp {args.command}: warning: no --config or --robot given: the probe heights were "
              f"read through the built-in printer's kinematics ({kinematics_words(controller)}), not "
              "necessarily your printer's; give its configuration with --config (or --robot)",
              file=sys.stderr)
    summary = "\n".join(result.summary_lines())
    from ..firmware.linear import get_linear_firmware

    fw = get_linear_firmware(args.firmware)
    config_name = f"{args.firmware}_config{fw.suffix}"
    files = [
        "summary.txt", "calibration.json", "robot.toml", config_name, "height_error.png",
        "height_error.svg", "height_error.csv", "probe_points.csv"]
    fig = plot_height_maps(result)
    hm = result.heights
    q = readings.nozzle_mm
    with OutputFolder(args.out_dir, made_by=f"deltacomp {args.command}") as folder:
        d = Path(folder.path)
        described = [line for name in files if name in FILE_TEXTS
                     for line in wrap_prose(f"{name}: {FILE_TEXTS[name]}")]
        described += wrap_prose(f"{config_name}: {FILE_TEXTS['config']}")
        atomic_write_text(d / "summary.txt",
                          summary + "\n\n" + "\n".join(wrap_prose("files: " + ", ".join(files))) + "\n"
                          + "\n".join(described) + "\n")
        write_json(d / "calibration.json", result.to_dict() | {"files": {
            **{n: FILE_TEXTS[n] for n in files if n in FILE_TEXTS}, config_name: FILE_TEXTS["config"]}})
        atomic_write_text(d / "robot.toml", ROBOT_HEADER.format(config=config_name) + result.robot.to_toml_string())
        atomic_write_text(d / config_name, result.config_text)
        save_figure(fig, d / "height_error.png")
        # every CSV deltacomp writes starts with its header line: what the columns mean is in
        # summary.txt and calibration.json ("files")
        write_csv(d / "height_error.csv", ["x_mm", "y_mm", "before_mm", "after_mm"],
                  zip(hm.xy_mm[:, 0].tolist(), hm.xy_mm[:, 1].tolist(), hm.before_mm.tolist(),
                      hm.after_mm.tolist()))
        write_csv(d / "probe_points.csv",
                  ["line", "x_printed_mm", "y_printed_mm", "z_printed_mm", "x_mm", "y_mm", "z_mm",
                   "residual_before_mm", "residual_after_mm"],
                  zip(list(readings.lines), *[readings.printed_mm[:, k].tolist() for k in range(3)],
                      *[q[:, k].tolist() for k in range(3)], result.residual_before_mm.tolist(),
                      result.residual_after_mm.tolist()))
    plt.close(fig)
    print(summary)
    print("\n".join(wrap_prose(f"wrote {', '.join(files)} into {args.out_dir}/")))
    return 0

"""The default layout sent with every recording, so that the first screen is useful without clicking.

::

    +-----------------------+----------------------------+------------------------+
    | run 1: aircraft, side | alpha           V          | poles (fixed bounds)   |
    | view; its readout     | q               theta      | phugoid poles (zoom)   |
    +-----------------------+ altitude        thrust     | wn                     |
    | run 2: aircraft, side | morph           controls   | zeta                   |
    | view; its readout     | throttle        alt. vs x  | events                 |
    +-----------------------+----------------------------+------------------------+

Side panels start collapsed (the time panel shows only its playback bar) and playback paused, so
the whole 1600x1000 screen goes to the views. One hue per run in every view (see
:data:`perchlink.viz.entities.RUN_COLORS`).
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb
from rerun.blueprint.encodings import TextLogColumn, TimelineColumn

from .entities import PHUGOID_BOUNDS, POLES_BOUNDS, SIDE_EXAGGERATION, TIMELINE, entity_name

PLOTS = (("alpha", "alpha [deg]"), ("V", "V [m/s]"), ("q", "q [deg/s]"), ("theta", "theta [deg]"),
         ("altitude", "altitude [m]"), ("thrust", "thrust [N]"))

#: The close-up camera, in the aircraft's earth-aligned frame at the cg (x forward, y right, z down,
#: metres): from the left and a little ahead, just above the wing plane (the boom and tail below it
#: stay visible, the outer wings' incidence shows as a change of chord angle), looking at a point between the cg and
#: the tail, so the wing, the boom (even swung down 60 deg) and the tail are all in frame.
MODES = ("short_period", "phugoid")
CLOSEUP_TARGET = (-0.25, 0.0, 0.15)
CLOSEUP_EYE = (0.8, -2.4, -0.45)


def _bounds(b) -> rrb.VisualBounds2D:
    """VisualBounds2D of ((re0, re1), (im0, im1)) with imaginary up (entities hold (re, -im))."""
    (x0, x1), (y0, y1) = b
    return rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])


def closeup_view(run: str) -> rrb.Spatial3DView:
    """The aircraft at true size, the camera on its cg (it follows the flight)."""
    return rrb.Spatial3DView(
        name=f"{run}: aircraft", origin=f"/{run}/world/pos", contents="$origin/**",
        eye_controls=rrb.EyeControls3D(position=CLOSEUP_EYE, look_target=CLOSEUP_TARGET, eye_up=(0.0, 0.0, -1.0)),
        line_grid=rrb.LineGrid3D(visible=False))


def default_blueprint(runs: Sequence[str], *, scale: float = 10.0, side_exaggeration: float = SIDE_EXAGGERATION,
                      max_thrust: float | None = None) -> rrb.Blueprint:
    """The layout for one or several runs (run names as given to the loggers). ``scale`` is kept for
    callers of the earlier layout (the flight-path view is the altitude-vs-distance view now);
    ``side_exaggeration`` is the one the runs' loggers draw that view with (its title says it). The throttle
    plot spans 0..1 and, given the aircraft's ``max_thrust`` (N), the thrust plot 0..max_thrust: a held
    throttle is a flat line, not its last digits' noise zoomed to fill the plot."""
    runs = [entity_name(r) for r in runs] or ["run"]

    def each(*subs: str) -> list[str]:
        return [f"/{r}/{s}" for r in runs for s in subs]

    legend = rrb.PlotLegend(corner="LeftBottom")  # one entry per run (measured and trim share the name)
    hidden = rrb.PlotLegend(visible=False)  # plots of several quantities per run: the title names the shades
    fixed = {"thrust": (0.0, 1.05 * max_thrust)} if max_thrust else {}
    top = rrb.PlotLegend(corner="LeftTop")  # plots drawn from 0: their lines start low, the legend goes up
    plots = [rrb.TimeSeriesView(name=title, origin="/", contents=each(f"plot/{key}/**"),
                                plot_legend=top if key in fixed else legend,
                                axis_y=rrb.ScalarAxis(range=fixed[key]) if key in fixed else None)
             for key, title in PLOTS]
    plots += [
        rrb.TimeSeriesView(name="morph [deg]: iota, theta_b dark, theta_t light", origin="/", plot_legend=hidden,
                           contents=each(*(f"plot/actuators/{a}/**" for a in ("iota", "theta_b", "theta_t")))),
        rrb.TimeSeriesView(name="controls [deg]: delta_e, delta_a light", origin="/", plot_legend=hidden,
                           contents=each(*(f"plot/actuators/{a}/**" for a in ("delta_e", "delta_a")),
                                         "command/delta_e", "command/delta_a")),
        rrb.TimeSeriesView(name="throttle [0..1]", origin="/", plot_legend=top,
                           axis_y=rrb.ScalarAxis(range=(0.0, 1.05)),
                           contents=each("plot/actuators/throttle/**", "command/throttle")),
    ]
    def readout(r: str) -> rrb.TextDocumentView:
        return rrb.TextDocumentView(name=r, origin=f"/{r}/readout", contents="$origin")

    if len(runs) == 1:  # a tall column: the numbers under the aircraft
        aircraft = [rrb.Vertical(closeup_view(runs[0]), readout(runs[0]), row_shares=[2, 1],
                                 name=f"{runs[0]}: aircraft")]
    else:  # one row per run: the numbers beside it (all seven lines stay visible)
        aircraft = [rrb.Horizontal(closeup_view(r), readout(r), column_shares=[3, 2], name=f"{r}: aircraft")
                    for r in runs]
    closeups = rrb.Vertical(*aircraft) if len(aircraft) <= 2 else rrb.Tabs(*aircraft, name="aircraft")
    up = "true scale" if side_exaggeration == 1 else f"altitude x{side_exaggeration:g}"
    side = rrb.Spatial2DView(name=f"altitude vs distance [m] ({up})", origin="/",
                             contents=each("side/**"))
    poles = rrb.Spatial2DView(name="poles [1/s, rad/s]", origin="/",
                              contents=each("poles/**") + ["/poles/axes", "/poles/wide/**"],
                              visual_bounds=_bounds(POLES_BOUNDS))
    phugoid = rrb.Spatial2DView(name="phugoid poles", origin="/",
                                contents=each("poles/**") + ["/poles/axes", "/poles/zoom/**"],
                                visual_bounds=_bounds(PHUGOID_BOUNDS))
    wn = rrb.TimeSeriesView(name="wn [rad/s]: short period, phugoid dark", origin="/", plot_legend=hidden,
                            contents=each(*(f"plot/modes/{m}/wn{x}" for m in MODES
                                            for x in ("", "_identified", "_sigma"))))
    zeta = rrb.TimeSeriesView(name="zeta [-]: short period, phugoid dark", origin="/", plot_legend=hidden,
                              contents=each(*(f"plot/modes/{m}/zeta{x}" for m in MODES
                                              for x in ("", "_identified", "_sigma"))))
    events = rrb.TextLogView(
        name="events", origin="/", contents=each("events", "notes"),
        columns=rrb.TextLogColumns(
            timeline_columns=[TimelineColumn(TIMELINE, visible=True), TimelineColumn("log_time", visible=False),
                              TimelineColumn("log_tick", visible=False)],
            text_log_columns=[TextLogColumn("EntityPath", visible=False), TextLogColumn("LogLevel", visible=False),
                              TextLogColumn("Body", visible=True)]))
    layout = rrb.Horizontal(  # two plot columns, ~390 px each: the time axis is labelled every 10 s
        closeups,
        rrb.Grid(*plots, side, grid_columns=2),
        rrb.Vertical(poles, phugoid, wn, zeta, events, row_shares=[3, 2, 2, 2, 2]),
        column_shares=[4.2, 7.8, 4],
    )
    return rrb.Blueprint(layout, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="paused"))

"""The default layout sent with every recording, so that the first screen is useful without clicking.

::

    +----------------------+-------------------------------+------------------+
    | aircraft close-up    | alpha    V         q          | poles (complex   |
    | (tab per run)        | theta    altitude  thrust     |  plane) | modes  |
    +----------------------+ morph    controls  throttle   +------------------+
    | flight path (x10)    |                               | events           |
    +----------------------+-------------------------------+------------------+
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from .entities import TIMELINE, entity_name

PLOTS = (("alpha", "alpha [deg]"), ("V", "V [m/s]"), ("q", "q [deg/s]"), ("theta", "theta [deg]"),
         ("altitude", "altitude [m]"), ("thrust", "thrust [N]"))


def default_blueprint(runs: Sequence[str], *, scale: float = 10.0) -> rrb.Blueprint:
    """The layout for one or several runs (run names as given to the loggers)."""
    runs = [entity_name(r) for r in runs] or ["run"]

    def each(sub: str) -> list[str]:
        return [f"/{r}/{sub}" for r in runs]

    plots = [rrb.TimeSeriesView(name=title, origin="/", contents=each(f"plot/{key}/**")) for key, title in PLOTS]
    plots += [
        rrb.TimeSeriesView(name="morph: iota, theta_b, theta_t [deg]", origin="/",
                           contents=[f"/{r}/plot/actuators/{a}/**" for r in runs
                                     for a in ("iota", "theta_b", "theta_t")]),
        rrb.TimeSeriesView(name="controls: delta_e, delta_a [deg]", origin="/",
                           contents=[f"/{r}/plot/actuators/{a}/**" for r in runs for a in ("delta_e", "delta_a")]
                           + [f"/{r}/command/{a}" for r in runs for a in ("delta_e", "delta_a")]),
        rrb.TimeSeriesView(name="throttle [0..1]", origin="/",
                           contents=each("plot/actuators/throttle/**") + each("command/throttle")),
    ]
    closeups = [rrb.Spatial3DView(name=f"{r}: aircraft", origin=f"/{r}/world/pos", contents="$origin/**")
                for r in runs]
    overview = rrb.Spatial3DView(name=f"flight path (aircraft x{scale:g})", origin="/", contents=each("world/**"))
    poles = rrb.Spatial2DView(name="poles: predicted (small) vs identified (large)", origin="/",
                              contents=each("poles/**") + ["/poles/**"])
    modes = rrb.TimeSeriesView(name="modes: wn [rad/s], zeta", origin="/", contents=each("plot/modes/**"))
    events = rrb.TextLogView(name="events", origin="/", contents=each("events") + each("notes"))
    layout = rrb.Horizontal(
        rrb.Vertical(rrb.Tabs(*closeups, name="aircraft"), overview, row_shares=[3, 2]),
        rrb.Grid(*plots, grid_columns=3),
        rrb.Vertical(rrb.Tabs(poles, modes, name="modes"), events, row_shares=[3, 2]),
        column_shares=[3, 5, 2],
    )
    return rrb.Blueprint(layout, rrb.TimePanel(state="expanded", timeline=TIMELINE), collapse_panels=False)

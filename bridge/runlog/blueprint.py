"""The view layout of a run in the rerun viewer: camera + marks, map, time series, Q table, text.

Sent by the system side (`bridge.runlog.log.RunLog.send_blueprint`) and stored in the merged
``.rrd``; the views find their data under the paths of `bridge.runlog.entities.Entities`.
"""

from __future__ import annotations

from bridge.runlog.analytics import disable_rerun_analytics
from bridge.runlog.entities import Entities

disable_rerun_analytics()  # before rerun is imported

import rerun.blueprint as rrb  # noqa: E402


def blueprint() -> rrb.Blueprint:
    """The view layout of a run: camera + marks, map, time series, Q table, text log.

    Sent by the system side (:meth:`RunLog.send_blueprint`); stored in the merged ``.rrd``.
    """
    e = Entities
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="camera: noisy frame + marks", origin=e.CAMERA_NOISY),
                rrb.Spatial2DView(name="camera: rendered", origin=e.CAMERA_RAW),
                rrb.BarChartView(name="ACSD", origin=e.ACSD),
                row_shares=[3, 2, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="map", origin="map"),
                rrb.Tabs(
                    rrb.TensorView(name="Q table", origin=e.Q_TABLE, contents="$origin"),
                    rrb.TensorView(name="visit counts", origin=f"{e.Q_TABLE}/counts"),
                    rrb.BarChartView(name="neighbours", origin=e.NEIGHBOURS),
                ),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    name="learning: reward, TDerr, action",
                    origin="learning",
                    contents=[f"+ {e.REWARD}", f"+ {e.TD_ERROR}", f"+ {e.ACTION}"],
                ),
                rrb.TimeSeriesView(
                    name="driving: Smoothness, lateral error, steering", origin="driving"
                ),
                rrb.TimeSeriesView(name="latency [ms]", origin=e.LATENCY),
                rrb.TextLogView(name="CAN and faults", origin="log"),
            ),
            column_shares=[3, 2, 3],
        ),
        collapse_panels=True,
    )


__all__ = ["blueprint"]

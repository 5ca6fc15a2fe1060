"""Write docs/foxglove-layout.json, the Foxglove layout for a cfflock log or live view (docs/logging.md):

    python scripts/foxglove_layout.py [OUT.json]

Built with foxglove-sdk's `foxglove.layouts`, so the panels' field names are the SDK's own, not hand-written JSON.
Left: a 3D panel (display frame `world`: drones, set-point segments, fence, obstacles, target from /scene; the
drones' frames from /tf). Right, top to bottom: dist_min, comp_max and clear_obj against their thresholds (the
/metrics fields and their dashed *_thr lines), every drone's estimated height (/fleet.est.z, one series per
array index), and the Log panel (/log). tests/test_foxglove.py checks the committed file is this script's output
and that every path names a field of the logged schemas.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "foxglove-layout.json"
#: (panel title, series: (path, label, dashed)) — the three flock metrics against their thresholds
METRIC_PLOTS = [
    ("separation dist_min [m] (bad below the threshold)",
     [("/metrics.dist_min", "dist_min", False), ("/metrics.dist_thr", "dist_thr", True)]),
    ("compactness comp_max [m] (bad above the threshold)",
     [("/metrics.comp_max", "comp_max", False), ("/metrics.comp_thr", "comp_thr", True)]),
    ("obstacle clearance clear_obj [m] (bad below the threshold)",
     [("/metrics.clear_obj", "clear_obj", False), ("/metrics.clear_thr", "clear_thr", True)]),
]
HEIGHT = "/fleet.est.z"  # one sub-series per drone index (index i = /mission.drones[i]); one drone: /fleet.est.z[3]


def _plot(title: str, series: list[tuple[str, str, bool]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, line_style="dashed" if dashed else "solid",
                             color="#e04040" if dashed else None) for path, label, dashed in series],
        show_legend=True, legend_display="floating", is_synced=True, x_axis_val="timestamp"))


def layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(title="flock", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none",
        topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(frame_id="world", size=20, divisions=20)}))
    height = fl.PlotPanel(title="height of each drone [m] (/fleet.est.z[i])", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=HEIGHT, label="z", array_expansion="byIndex")], show_legend=False,
        is_synced=True, x_axis_val="timestamp"))
    log = fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render="/log"))
    right = [fl.SplitItem(proportion=1, content=_plot(title, series)) for title, series in METRIC_PLOTS]
    right += [fl.SplitItem(proportion=1, content=height), fl.SplitItem(proportion=1, content=log)]
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=right))]))


def render() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=1) + "\n"


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    out.write_text(render())
    print(f"wrote {out}")

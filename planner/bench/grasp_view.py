"""An offline HTML page of `grasps_for_task`'s answer: the cloud, the task grasps, the next view.

    write_grasp_page('view.html', cloud, result, 'mug: drink')

One self-contained file (the report's vendored plotly.js gl3d bundle inlined; nothing fetched):
the cloud (at most `DISPLAY_POINTS`, evenly strided), each grasp as a gripper glyph coloured by
its task score with its rank and scores on hover, and an arrow toward Affordance-VP's next camera
when asked for.
"""

from __future__ import annotations

import html
import json
from importlib import resources
from pathlib import Path

import numpy as np

from jaxgrasp.files import check_out_file, write_text_atomic
from planner.bench.report import grasp_glyphs

DISPLAY_POINTS = 4096
#: Length of the arrow toward Affordance-VP's next camera (m).
VIEW_ARROW = 0.15

_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>{title}</title>
<style>body{{margin:0;font:14px sans-serif}}#plot{{width:100vw;height:92vh}}</style>
<script>{plotly}</script></head>
<body><div style="padding:6px 10px">{title}: {count} grasps, best first (colour: task score)</div>
<div id="plot"></div>
<script type="application/json" id="data">{data}</script>
<script>
const d = JSON.parse(document.getElementById('data').textContent);
const traces = [{{type: 'scatter3d', mode: 'markers', name: 'cloud', x: d.cloud[0], y: d.cloud[1],
  z: d.cloud[2], marker: {{size: 1.5, color: '#888'}}, hoverinfo: 'skip'}}];
d.grasps.forEach((g, i) => traces.push({{type: 'scatter3d', mode: 'lines', name: '#' + (i + 1),
  x: g.x, y: g.y, z: g.z, line: {{width: i ? 4 : 8, color: g.colour}},
  hovertext: g.label, hoverinfo: 'text', showlegend: i < 10}}));
if (d.view) traces.push({{type: 'scatter3d', mode: 'lines+markers+text', name: 'next view',
  x: d.view[0], y: d.view[1], z: d.view[2], text: ['', 'next view (toward the camera)'],
  line: {{width: 5, color: '#d62728'}},
  marker: {{size: [0, 6], color: '#d62728', symbol: 'diamond'}}}});
Plotly.newPlot('plot', traces,
  {{scene: {{aspectmode: 'data'}}, margin: {{l: 0, r: 0, t: 0, b: 0}}}});
</script></body></html>
"""

#: The glyph's points in drawing order: fingertip, finger base, other base, other tip, and
#: from the palm's centre back along the wrist.
_ORDER = [0, 1, 2, 3, None, 4, 5]


def _colour(score: float) -> str:
    """Red (0) to green (1)."""
    s = float(np.clip(score, 0.0, 1.0))
    return f"rgb({int(220 * (1 - s))},{int(180 * s + 40)},60)"


def grasp_page(cloud, result, title: str) -> str:
    """The page's HTML for cloud [P, 3] and a `TaskGrasps` result."""
    cloud = np.asarray(cloud, np.float64)
    if len(cloud) > DISPLAY_POINTS:
        cloud = cloud[np.linspace(0, len(cloud) - 1, DISPLAY_POINTS).astype(int)]
    glyphs = grasp_glyphs(np.asarray(result.poses, np.float64)[:, :3, :4],
                          np.asarray(result.widths, np.float64))   # fingers at the contacts
    grasps = []
    for i, g in enumerate(glyphs):
        pts = [None if j is None else np.round(g[j], 4).tolist() for j in _ORDER]
        xyz = [[None if p is None else p[k] for p in pts] for k in range(3)]
        label = (f"#{i + 1}: task {result.task_scores[i]:.3f}, proposal "
                 f"{result.proposal_scores[i]:.3f}, width {1000 * result.widths[i]:.0f} mm")
        grasps.append({"x": xyz[0], "y": xyz[1], "z": xyz[2], "label": label,
                       "colour": _colour(result.task_scores[i])})
    view = None
    if result.next_view is not None:
        # An arrow from the cloud's centre toward the camera, `VIEW_ARROW` long: the camera itself
        # stands half a metre away and would shrink the object to a speck.
        centre = cloud.mean(0)
        toward = np.asarray(result.next_view.position, np.float64) - centre
        tip = centre + VIEW_ARROW * toward / max(np.linalg.norm(toward), 1e-9)
        view = np.round(np.stack([centre, tip], 1), 4).tolist()
    data = {"cloud": np.round(cloud.T, 4).tolist(), "grasps": grasps, "view": view}
    plotly = resources.files("planner.bench").joinpath("report_assets", "plotly-gl3d.min.js")
    return _PAGE.format(title=html.escape(title), count=len(grasps),
                        plotly=plotly.read_text("utf-8"),
                        data=json.dumps(data, allow_nan=False).replace("<", "\\u003c"))


def write_grasp_page(path, cloud, result, title: str, argument: str = "--html") -> Path:
    """Writes `grasp_page(...)` to `path` atomically; ValueError naming `argument` when it
    cannot be written."""
    check_out_file(path, argument, "view.html")
    write_text_atomic(path, grasp_page(cloud, result, title))
    return Path(path)

"""Checks of the benchmark's instrument on a built folder's tables, policy-free: do they measure
what docs/benchmark.md says they measure?

    report = instrument_checks(tables, meta)     # the build writes report.format() to
    report.bounds_hold, report.hidden_holds      # DIR/instrument.txt

(a) Per pair, after the initial view, the network's AP lies between the mesh rules that bound it
(mean `ap_gt_both_initial` <= mean `ap_net_initial` <= mean `ap_gt_initial`); skipped without a
network frontend. (b) Under the 'hidden' protocol every included episode's initial view sees under
`jaxgrasp.world.episode.MAX_VISIBLE` of the task region. (c) Per AP table, the share of
(episode, view) cells exactly 0 and exactly 1 (a saturated table cannot rank views). (d) The
episodes the build excluded, per pair (meta.json's "excluded").
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.world.episode import MAX_VISIBLE
from planner.bench.results import AP_TABLES, excluded_by_pair, format_excluded

#: The file the build writes `InstrumentReport.format()` to, in the benchmark folder.
INSTRUMENT_FILE = "instrument.txt"


@dataclasses.dataclass(frozen=True)
class InstrumentReport:
    """What `instrument_checks` found.

    Attributes:
      network: whether the folder holds the network frontend's APs (any finite `ap_net_initial`).
      bounds: pair -> (mean ap_gt_both_initial, mean ap_net_initial, mean ap_gt_initial), NaN for
        a pair without episodes; empty without a network.
      bounds_hold: whether every pair with episodes has its network AP between the bounds; None
        without a network.
      protocol: meta.json's settings.protocol.
      max_visible: the largest `visible_initial` of the included episodes (NaN without any).
      hidden_holds: under 'hidden', whether every one is under `MAX_VISIBLE`; None otherwise.
      saturation: AP table -> (share of cells exactly 0, share exactly 1) over its finite
        (episode, view) cells; NaN where it has none.
      excluded: `planner.bench.results.excluded_by_pair` of meta.json.
    """

    network: bool
    bounds: dict
    bounds_hold: bool | None
    protocol: str
    max_visible: float
    hidden_holds: bool | None
    saturation: dict
    excluded: dict

    @property
    def holds(self) -> bool:
        """Whether no check failed (a skipped one does not fail)."""
        return self.bounds_hold is not False and self.hidden_holds is not False

    def format(self) -> str:
        """The report as text (the build's instrument.txt)."""
        lines = ["instrument checks: " + ("all hold" if self.holds else "SOME FAIL"), ""]
        if not self.network:
            lines.append("(a) network AP between the mesh bounds after the initial view: skipped "
                         "(no network frontend: ap_net is NaN)")
        else:
            lines.append("(a) network AP between the mesh bounds after the initial view "
                         f"(mean ap_gt_both <= mean ap_net <= mean ap_gt, x 100): "
                         f"{_verdict(self.bounds_hold)}")
            for pair, (low, net, high) in self.bounds.items():
                state = ("no episodes" if np.isnan(net) else
                         _verdict(bool(low <= net <= high)))
                lines.append(f"  {pair}: {_hundred(low)} <= {_hundred(net)} <= {_hundred(high)}"
                             f"  {state}")
        if self.hidden_holds is None:
            lines.append(f"(b) initial view under {MAX_VISIBLE:.0%} of the task region: skipped "
                         f"(protocol {self.protocol!r}, not 'hidden')")
        else:
            lines.append(f"(b) initial view under {MAX_VISIBLE:.0%} of the task region in every "
                         f"included episode: {_verdict(self.hidden_holds)} (max "
                         f"{_hundred(self.max_visible)} %)")
        lines.append("(c) AP cells (episode x view) exactly 0 / exactly 1, %:")
        for table, (zero, one) in self.saturation.items():
            lines.append(f"  {table}: {_hundred(zero)} / {_hundred(one)}")
        lines.append("(d) " + format_excluded(self.excluded))
        return "\n".join(lines) + "\n"


def _verdict(flag: bool | None) -> str:
    return {True: "holds", False: "FAILS", None: "skipped"}[flag]


def _hundred(value: float) -> str:
    return "-" if np.isnan(value) else f"{100 * value:.1f}"


def _share(mask, cells) -> float:
    return float(mask[cells].mean()) if cells.any() else float("nan")


def instrument_checks(tables: dict, meta: dict) -> InstrumentReport:
    """The `InstrumentReport` of a folder's tables and meta (`outcomes.load_benchmark`)."""
    pair = np.asarray(tables["pair"])
    network = bool(np.isfinite(tables["ap_net_initial"]).any())
    bounds = {}
    if network:
        for i, name in enumerate(meta["pairs"]):
            rows = pair == i
            bounds[name] = tuple(float(np.nanmean(tables[t][rows])) if rows.any()
                                 else float("nan")
                                 for t in ("ap_gt_both_initial", "ap_net_initial",
                                           "ap_gt_initial"))
    checked = [low <= net <= high for low, net, high in bounds.values() if not np.isnan(net)]
    protocol = str(meta.get("settings", {}).get("protocol", "?"))
    visible = np.asarray(tables["visible_initial"], np.float64)
    max_visible = float(visible.max()) if visible.size else float("nan")
    saturation = {}
    for table in AP_TABLES:
        values = np.asarray(tables[table], np.float64)
        cells = np.isfinite(values)
        saturation[table] = (_share(values == 0, cells), _share(values == 1, cells))
    return InstrumentReport(
        network=network, bounds=bounds, bounds_hold=all(checked) if network else None,
        protocol=protocol, max_visible=max_visible,
        hidden_holds=bool(np.all(visible < MAX_VISIBLE)) if protocol == "hidden" else None,
        saturation=saturation, excluded=excluded_by_pair(meta))

"""Monte Carlo campaigns and the break map: many randomized `gs sim` missions in parallel, one report.

params (what a run draws and its `--set` overrides), execute (flying runs on a process pool, serially
or on Dask), progress (the tqdm bar), report (runs.csv and the report), plots (figures), monte_carlo
(`gs sim --monte-carlo N`) and break_map (`gs sim --break-map`). The names below are the API the CLI
and the tests use. Part of apps: may import anything of the project (it flies runs with apps.runner).
"""

from groundstation.apps.campaign.break_map import DEFAULT_PANELS, run_break_map
from groundstation.apps.campaign.execute import TRACK_SKIP_S, execute, execute_run, make_task, tracking_error
from groundstation.apps.campaign.monte_carlo import rebuild_report, run_campaign
from groundstation.apps.campaign.params import (
    COLUMNS,
    DEFAULT_DURATION_S,
    MIN_START_SPACING_M,
    OUTCOME_COLUMNS,
    PARAM_COLUMNS,
    RANGES,
    Base,
    RunParams,
    config_from_snapshot,
    draw_run,
    monte_carlo_run_config,
    parse_run_spec,
    reproduce_commands,
    run_overrides,
)
from groundstation.apps.campaign.plots import plot_break_map, plot_min_separation
from groundstation.apps.campaign.progress import TextProgress
from groundstation.apps.campaign.report import campaign_report, read_csv, report_markdown, write_csv

__all__ = [
    "COLUMNS",
    "DEFAULT_DURATION_S",
    "DEFAULT_PANELS",
    "MIN_START_SPACING_M",
    "OUTCOME_COLUMNS",
    "PARAM_COLUMNS",
    "RANGES",
    "TRACK_SKIP_S",
    "Base",
    "RunParams",
    "TextProgress",
    "campaign_report",
    "config_from_snapshot",
    "draw_run",
    "execute",
    "execute_run",
    "make_task",
    "monte_carlo_run_config",
    "parse_run_spec",
    "plot_break_map",
    "plot_min_separation",
    "read_csv",
    "rebuild_report",
    "report_markdown",
    "reproduce_commands",
    "run_break_map",
    "run_campaign",
    "run_overrides",
    "tracking_error",
    "write_csv",
]

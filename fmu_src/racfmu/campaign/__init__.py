"""Monte Carlo robustness campaigns (``racfmu campaign SPEC.toml``), by stage.

- :mod:`racfmu.campaign.spec`: the spec read and checked, the cases it draws;
- :mod:`racfmu.campaign.store`: the results folder (its lock, cases.jsonl, resume, tables);
- :mod:`racfmu.campaign.runner`: the cases on dask.distributed;
- :mod:`racfmu.campaign.campaign_report`: the HTML report (statistics, envelopes, worst cases).
"""

from racfmu.campaign.runner import CampaignResult, engine_files, run_campaign, run_case
from racfmu.campaign.spec import (
    CampaignError,
    CampaignSpec,
    Dispersion,
    case_table,
    check_spec,
    overrides_of,
    parameter_names,
    read_spec,
    sample,
)
from racfmu.campaign.store import load_results, write_results

__all__ = ["CampaignError", "CampaignResult", "CampaignSpec", "Dispersion", "case_table",
           "check_spec", "engine_files", "load_results", "overrides_of", "parameter_names",
           "read_spec", "run_campaign", "run_case", "sample", "write_results"]

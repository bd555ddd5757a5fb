"""Randomised Monte Carlo safety campaigns of the safe vector field.

A campaign file (TOML, :mod:`flightlab.campaign.spec`) describes random families
of curves, obstacles, sensors and gains; :mod:`~flightlab.campaign.sampling`
draws run ``index`` from ``(campaign, seed, index)`` alone;
:mod:`~flightlab.campaign.execute` flies it (kinematic runner or the simulator
in-process); :mod:`~flightlab.campaign.backends` fans runs out to a local
process pool or a Ray cluster; :mod:`~flightlab.campaign.store` keeps results
in CSV/Parquet and resumes; :mod:`~flightlab.campaign.report` gives violation
counts with a Clopper–Pearson bound. The console command is ``campaign``.
"""

from flightlab.campaign.spec import CampaignError, CampaignSpec, example, load_campaign

__all__ = ["CampaignError", "CampaignSpec", "example", "load_campaign"]

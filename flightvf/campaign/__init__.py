"""Randomised Monte Carlo safety campaigns of the safe vector field.

A campaign file (TOML, :mod:`flightvf.campaign.spec`) describes random families
of curves, obstacles, sensors and gains; :mod:`~flightvf.campaign.sampling`
draws run ``index`` from ``(campaign, seed, index)`` alone;
:mod:`~flightvf.campaign.execute` flies it (kinematic runner or the simulator
in-process); :mod:`~flightvf.campaign.backends` fans runs out to a local
process pool or a Ray cluster; :mod:`~flightvf.campaign.store` keeps results
in CSV/Parquet and resumes; :mod:`~flightvf.campaign.report` gives violation
counts with a Clopper–Pearson bound. The console command is ``campaign``.
"""

from flightvf.campaign.spec import CampaignError, CampaignSpec, example, load_campaign

__all__ = ["CampaignError", "CampaignSpec", "example", "load_campaign"]

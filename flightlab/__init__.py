"""The top floor: experiments and apps built on ``flightvf``, ``sim`` and ``bridge``.

Campaigns, the paper's reproductions, plots, the in-process quadrotor runner
(``flightlab.fly``) and the demo that runs the simulator and commander processes.
Nothing below imports this package.
"""

"""Vertical vehicle model of a four-axle passenger car (the thesis's models): parameter sets
(``params``), equations of motion (``matrices``), predictions (``response``), time-domain
simulation for the simulated source (``simulate``) and ``carbody model`` (``cli``).
See docs/model.md."""

"""The analysis of recordings: 20-s sequences, r.m.s. and spectra, bounce and bending peaks,
modal identification, comfort and frequency weighting, speed bins, many sessions at once.

``session`` analyses one session (``analyse``); ``spectra``, ``modal``, ``comfort`` and
``weighting`` are the pure maths it calls; ``batch`` runs many sessions on the machine's cores.
Nothing here imports plotting, Rerun or the command line (docs/analysis.md).
"""

"""Rerun: the replay of a recorded session (``session``), its decimation and spectrogram filters
(``filters``), its timelines (``timebase``), the viewer processes (``viewer``) and the live view
of a running recording (``live_view``). The only place that imports rerun (docs/replay.md).
"""

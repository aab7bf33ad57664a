"""The lab demonstrator's analysis: stepped-sine accelerance of the scale carbody per frequency,
resonance, peak and damping, comparisons with and without anti-bending bars (``analysis``), and
the chapter-6 beam model's prediction for the bench (``model``) (docs/lab.md). The acquisition
itself is ``logger.lab``.
"""

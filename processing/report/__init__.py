"""The HTML report of an analysis and its figures (``html``: the page, ``plots``: matplotlib
figures). The only place of the analysis side that imports matplotlib (docs/analysis.md, Report).
"""

"""Many sessions as one campaign on Dask: each session analysed once (cached by content,
configuration and version), Parquet datasets per table, comparisons per speed bin, direction,
km and date (``run``; docs/analysis.md, Campaigns).
"""

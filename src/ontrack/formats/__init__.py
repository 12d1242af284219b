"""File contracts: what ontrack writes and reads, with no torch.

- :mod:`ontrack.formats.evaluation`: the evaluation directory (``per_sample.parquet``,
  ``summary.json``, the predictions Parquet), its names and columns, and its typed reader.
- :mod:`ontrack.formats.predictions`: prediction files of any model (the Argoverse 2 submission
  Parquet, ontrack's Parquet, the nuScenes prediction-challenge JSON).

Everything above (scoring, evaluation, reports, figures) reads these files through this
package only.
"""

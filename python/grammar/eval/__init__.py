"""The evaluations: the benchmarks of docs/RESULTS.md (noisy.py, video.py, caliscope.py: `grammar
eval NAME`, sharing harness.py's clips and command line), the validation metrics of trained motion
models (evaluate.py, docs/MODEL.md) and the picture of the noisy-joints fits (fits.py). Every metric
they share is metrics.py's. They fit through the public API (grammar.api) only."""

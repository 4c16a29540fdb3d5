"""Runs: what every long job (training, depth training, benchmark) writes and reads back.

``checkpoint``: weights directories and resumable optimiser state; ``log``: the per-iteration CSV and its
plots; ``folders``: output folders and report pairs; ``threads``: the thread settings of a job.
"""

"""Benchmarks (`cdm bench`): one module per section, above everything they time.

`cli` runs the sections and merges their results; `timing` holds what they share (the
reference workload that makes figures comparable across machines); `qp`, `inference`
and `pipeline` time the friction-cone QP, the CDM loop and the five live processes.
"""

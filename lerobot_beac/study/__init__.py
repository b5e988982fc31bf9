"""beac-study: the paper's studies as data, run through LeRobot's own CLIs.

`spec` reads a study file (configs/studies/*.json) into runs, `runner` executes them
(resumable, in parallel, locally or through submitit), `results` owns results.jsonl, and
`report` turns results.jsonl into markdown tables and figures.
"""

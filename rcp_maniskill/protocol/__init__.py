"""`rcp reproduce`: the protocol of one task as a list of job-sized stages, run within a budget.

    stages.py     the stage kinds (one table), the plan of a profile, where a task's files live
    currency.py   what makes a stage's product current (shipped weights of the recipe now, their cells)
    stage_log.py  `results/<task>/stages.jsonl`: the one reader and appender
    estimate.py   each stage's expected minutes, from the stage log or a stated default
    runner.py     one handler per stage kind, the job loop, the heartbeat
    carry.py      a training that does not fit one job, carried to the next
    status.py     what `rcp status` prints
    benchmark.py  `results/<task>/benchmark.md`, from the stage log

Reports (`report.py`) sit below: they import nothing from here.
"""

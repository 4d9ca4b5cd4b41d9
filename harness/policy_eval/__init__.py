"""Policy evaluation through imagination: the engine of the ``policy-eval``, ``policy-replay`` and ``progress``
suites (``docs/protocols.md#policy-evaluation``).

    episodes.py      evaluation episodes (test seeds x tasks, horizons) and the jobs they are cut into
    worker.py        EvalWorker: runs a job (simulator, closed loop, replay), keeping simulators and models
    executors.py     where jobs run: the Executor interface and the local executor
    ray_executor.py  the Ray executor: one actor per worker, streaming, retries (docs/distributed.md)
    runner.py        run_policy_suite: real results (cached), imagined results, aggregates, the report

Importing this package imports nothing heavy (no torch, no simulator, no Ray).
"""

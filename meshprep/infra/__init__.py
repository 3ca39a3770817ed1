"""Infrastructure under every stage: input errors, atomic writes and the guard, limits and
header claims, progress, peak memory, compiled loops, and the executors (in process, threads,
processes, a Dask cluster) that run a stage's tasks."""

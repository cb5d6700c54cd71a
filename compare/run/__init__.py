"""Running a suite: its tasks cut into lockstep batches and handed to an executor
(serial, worker processes, Dask), the results assembled into the store as they
arrive, and the task-cost model that orders and projects the work."""

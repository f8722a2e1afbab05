"""The application: the `rlks` command, the in-process session, launch, replay, the live view, the
pictures and the benchmarks."""

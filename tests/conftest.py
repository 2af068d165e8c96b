import os

os.environ.setdefault("OMP_NUM_THREADS", "2")


def pytest_configure(config):
    """One torch and one BLAS thread in the test process, as the episodes' CLIs set in their
    ``main`` (sim.cli.one_thread_per_process): the tests' episodes run as the CLIs' do."""
    from sim.cli import one_thread_per_process

    one_thread_per_process()

import logging
import threading

from net.drops import LOGGER_NAME, DropCounter


def test_counts_per_reason_and_logs_only_the_first_of_each(caplog):
    drops = DropCounter()
    with caplog.at_level(logging.WARNING, logger=LOGGER_NAME):
        drops.count("stale", "step 3 < 4")
        drops.count("stale", "step 2 < 4")
        drops.count("shape", "w is (14,)")
    assert drops.snapshot() == {"stale": 2, "shape": 1}
    assert drops.total() == 3
    messages = [r.getMessage() for r in caplog.records if r.name == LOGGER_NAME]
    assert len(messages) == 2
    assert "stale" in messages[0] and "step 3 < 4" in messages[0]
    assert "w is (14,)" in messages[1]


def test_snapshot_is_a_copy():
    drops = DropCounter()
    drops.count("lost")
    snap = drops.snapshot()
    snap["lost"] = 100
    assert drops.snapshot() == {"lost": 1}


def test_concurrent_counting_loses_nothing_and_logs_once(caplog):
    drops = DropCounter()
    start = threading.Barrier(8)

    def hammer() -> None:
        start.wait()
        for _ in range(2000):
            drops.count("malformed", "x")

    threads = [threading.Thread(target=hammer) for _ in range(8)]
    with caplog.at_level(logging.WARNING, logger=LOGGER_NAME):
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert drops.snapshot() == {"malformed": 16000}
    assert len([r for r in caplog.records if r.name == LOGGER_NAME]) == 1

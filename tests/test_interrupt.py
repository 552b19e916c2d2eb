"""SIGINT / SIGTERM become a stop request honoured at a safe point."""

import os
import signal

import pytest

from seqpgm._util.interrupt import stop_requests


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_sets_the_request_and_handlers_are_restored(sig):
    before = signal.getsignal(sig)
    with stop_requests() as request:
        assert request.signal_number is None and request.signal_name == ""
        os.kill(os.getpid(), sig)
        assert request.signal_number == sig
        assert request.signal_name == signal.Signals(sig).name
    assert signal.getsignal(sig) is before


def test_a_second_signal_stops_at_once():
    with stop_requests(), pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)

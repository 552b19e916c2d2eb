"""Validation: every problem found, with its count and first rows."""

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import DataError
from seqpgm.market.data import LoadPolicy, load_bars, validate_bars
from tests.market import PROBLEM_COUNTS, corrupt, tiny_bars, write_bars


@pytest.mark.parametrize("kind", sorted(PROBLEM_COUNTS))
def test_each_problem_is_found_with_count_and_first_rows(tmp_path, bars_frame, kind):
    path = write_bars(corrupt(bars_frame, kind), tmp_path / "b.csv")
    report = validate_bars(path)
    found = {p.kind: p for p in report.problems}
    assert kind in found, report.format()
    assert found[kind].count == PROBLEM_COUNTS[kind]
    assert found[kind].examples, found[kind]
    # The verdict is the one `train` gives under its default policy ...
    refused = LoadPolicy().to_dict()[kind] == "error"
    assert report.ok is not refused
    assert ("cannot be used as is" in report.format()) is refused
    # ... and under a policy that refuses this kind, the data cannot be used.
    strict = validate_bars(path, policy=[f"{kind}=error"])
    assert not strict.ok and "cannot be used as is" in strict.format()
    if kind in {"duplicates", "nonfinite", "ohlc", "negative_volume", "nonpositive"}:
        assert "b.csv line" in found[kind].describe()


def test_clean_data_has_no_problems(tmp_path, bars_frame):
    report = validate_bars(write_bars(bars_frame, tmp_path / "bars.csv"))
    assert report.ok and report.n_rows == 3 * 3 * 240 and report.frequency == "intraday"


def _blank_timestamps(frame: pd.DataFrame, rows: list[int]) -> pd.DataFrame:
    frame = frame.copy()
    frame["timestamp"] = frame["timestamp"].astype(str)
    frame.loc[rows, "timestamp"] = ""
    return frame


def test_rows_without_a_timestamp_are_a_problem(tmp_path, bars_frame):
    path = write_bars(_blank_timestamps(bars_frame, [4, 9, 20, 21]), tmp_path / "b.csv")
    report = validate_bars(path)
    # The other checks leave those rows out: no spurious duplicates; the bars lost are gaps.
    problem, gaps = report.problems
    assert problem.kind == "missing_timestamp" and problem.count == 4
    assert gaps.kind == "gaps" and gaps.count == 4
    assert problem.examples == (
        "b.csv line 6 (S0_00 no timestamp)",
        "b.csv line 11 (S0_00 no timestamp)",
        "b.csv line 22 (S0_00 no timestamp)",
    )
    assert report.last == str(bars_frame["timestamp"].max())


def test_duplicates_say_how_many_differ(tmp_path, bars_frame):
    again = bars_frame.iloc[[10, 11, 12]].copy()
    again.loc[again.index[1], "volume"] += 1.0
    path = write_bars(pd.concat([bars_frame, again], ignore_index=True), tmp_path / "b.csv")
    (problem,) = [p for p in validate_bars(path).problems if p.kind == "duplicates"]
    assert problem.message == (
        "3 duplicated (symbol, timestamp) row(s), 1 of them with values that differ from the "
        "row they repeat"
    )
    same = pd.concat([bars_frame, bars_frame.iloc[[10]]], ignore_index=True)
    (problem,) = [
        p
        for p in validate_bars(write_bars(same, tmp_path / "s.csv")).problems
        if p.kind == "duplicates"
    ]
    assert problem.message.endswith("all with the same values as the row they repeat")


def test_duplicates_with_nan_in_the_same_place_do_not_differ(tmp_path, bars_frame):
    frame = bars_frame.copy()
    frame.loc[10, "amount"] = np.nan
    frame = pd.concat([frame, frame.iloc[[10]]], ignore_index=True)
    (problem,) = [
        p
        for p in validate_bars(write_bars(frame, tmp_path / "b.csv")).problems
        if p.kind == "duplicates"
    ]
    assert "all with the same values" in problem.message


def _daily(days: int = 30) -> pd.DataFrame:
    return tiny_bars(n_sectors=1, stocks_per_sector=3, days=days, bars_per_day=1)


def test_one_stray_intraday_row_does_not_make_daily_bars_intraday(tmp_path):
    daily = _daily()
    stray = daily.iloc[[5]].assign(timestamp=daily["timestamp"].iloc[5] + pd.Timedelta("10h31min"))
    frame = pd.concat([daily.iloc[:6], stray, daily.iloc[6:]], ignore_index=True)
    report = validate_bars(write_bars(frame, tmp_path / "d.csv"))
    assert report.frequency == "daily"
    (problem,) = report.problems  # and no gaps in the other symbols because of it
    assert problem.kind == "mixed_frequency" and problem.count == 1
    assert "1 extra bar(s) of daily symbols away from the daily bars' time of day 00:00:00" in (
        problem.message
    )
    assert problem.examples == (f"d.csv line 8 (S0_00 {stray['timestamp'].iloc[0]})",)


def test_an_intraday_symbol_among_daily_ones_is_a_problem(tmp_path):
    minute = tiny_bars(n_sectors=1, stocks_per_sector=1, days=2).assign(symbol="MIN")
    frame = pd.concat([_daily(5), minute], ignore_index=True)
    report = validate_bars(write_bars(frame, tmp_path / "d.csv"))
    assert report.frequency == "daily"
    (problem,) = report.problems
    assert problem.kind == "mixed_frequency" and problem.count == len(minute)
    assert f"{len(minute)} row(s) of 1 symbol(s) with several bars a day" in problem.message


def test_a_daily_symbol_among_intraday_ones_is_a_problem(tmp_path, bars_frame):
    daily = _daily(3).assign(symbol="DAY")
    frame = pd.concat([bars_frame, daily], ignore_index=True)
    report = validate_bars(write_bars(frame, tmp_path / "d.csv"))
    assert report.frequency == "intraday"
    found = {p.kind: p for p in report.problems}
    assert found["mixed_frequency"].count == 3
    assert "row(s) of 1 symbol(s) with one bar a day, in intraday data" in (
        found["mixed_frequency"].message
    )


def test_validate_and_train_give_one_verdict_under_one_policy(tmp_path, bars_frame):
    """`validate` refused late-starting symbols and an 'n/a' close that `train` accepts."""
    frame = corrupt(bars_frame, "late_start").astype({"close": object})
    frame.loc[frame.index[40], "close"] = "n/a"
    path = write_bars(frame, tmp_path / "b.csv")
    report = validate_bars(path)
    assert {p.kind for p in report.problems} == {"late_start", "nonfinite"}
    load_bars(path)  # train's default policy accepts them ...
    assert report.ok  # ... and so does validate's
    text = report.format()
    assert "2 problem(s), each handled by the load policy as `train` will" in text
    assert "-> policy late_start=keep" in text and "-> policy nonfinite=drop" in text
    with pytest.raises(DataError, match="nonfinite"):
        load_bars(path, LoadPolicy(nonfinite="error"))
    strict = validate_bars(path, policy=["nonfinite=error"])
    assert not strict.ok and [p.kind for p in strict.refused] == ["nonfinite"]
    assert "--policy nonfinite=drop accepts them" in strict.format()


def test_a_missing_close_is_named_once(tmp_path, bars_frame):
    """Bars without close printed "absent optional columns: close" beside the real problem."""
    path = write_bars(bars_frame.drop(columns="close"), tmp_path / "b.csv")
    text = validate_bars(path).format()
    assert "required column(s) close not found" in text
    assert "optional columns: close" not in text

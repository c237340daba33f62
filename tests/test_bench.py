"""mocapcam bench: the whole-command table's arithmetic (the timings themselves are
measured by `mocapcam bench`, not asserted here)."""

from mocapcam.bench import Measure, _command_table


def test_command_table_separates_fixed_cost_from_steady_rate() -> None:
    one = Measure(1, wall_s=2.0, cpu_s=1.5)  # start-up, model load, priming, closing
    many = Measure(2001, wall_s=12.0, cpu_s=11.5)  # 2,000 more frames in 10 s
    dec = Measure(2001, wall_s=4.0, cpu_s=4.002)  # 500 fps decode only
    row = _command_table([("720p", one, many, dec)]).splitlines()[4].split()
    assert row[0] == "720p" and row[1] == "2001"
    assert float(row[2]) == 1.5 and float(row[3]) == 11.5
    assert round(float(row[4])) == 500
    assert round(float(row[5])) == 174  # 2001 / 11.5 s
    assert float(row[7]) == 200  # (2001 - 1) / (11.5 - 1.5)
    assert float(row[8]) == 0.4  # 200 / 500

"""scripts/sim_to_real.py --plot-csv: a report's tables become one figure without running anything."""

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "sim_to_real.py"
HEADER = ("policy,nfe,humans,visibility,world,perception,latency_profile,episodes,success,success_ci_low,"
          "success_ci_high\n")


def test_plot_csv_draws_the_cells_of_several_tables_and_runs_nothing(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text(HEADER + "p1,4,5,visible,kinematic,-,zero,10,1.0,0.7,1.0\n"
                 "p1,4,5,visible,twin-rollers,lidar,jetson-agx-orin,10,0.9,0.6,0.98\n")
    b.write_text(HEADER + "p2,100,5,visible,kinematic,-,zero,10,1.0,0.7,1.0\n")
    out = subprocess.run([sys.executable, str(SCRIPT), "--plot-csv", str(a), str(b), "--out", str(tmp_path / "fig"),
                          "--work", str(tmp_path / "work")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    assert not (tmp_path / "work").exists()  # nothing ran

"""The quickstart example runs as a user types it (tiny settings)."""

import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "quickstart.py"


def test_quickstart_runs(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, str(EXAMPLE), "--steps", "200", "--learning-starts", "100", "--net-arch", "8",
         "--save-path", str(tmp_path / "model")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "ParamTanhPolicy on Pendulum-v1: evaluation reward" in result.stdout
    assert "learned k  at the start state" in result.stdout
    assert (tmp_path / "model.zip").is_file()

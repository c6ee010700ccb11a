"""``[clock]`` and ``[gcs]`` in a fleet file: top-level defaults, per-vehicle overrides, and
values out of range refused naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import ConfigError, load_config

FLEET = """
[fleet]
name = "c"
[zenoh]
insecure = true
[clock]
time_base = "gps"
max_offset_s = 0.025
[gcs]
ttc_threshold_s = 8.0
[[vehicles]]
id = 0
target = [0.0, 0.0, -3.0]
[vehicles.gcs]
component_url = "udpout:127.0.0.1:14580"
[[vehicles]]
id = 1
target = [0.0, 5.0, -3.0]
[vehicles.clock]
max_offset_s = -1
"""


def test_clock_and_gcs_tables_merge_and_bad_values_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET)
    c = load_config(path, 0)
    assert (c.clock.time_base, c.clock.max_offset_s, c.clock.wait_s) == ("gps", 0.025, 4.0)
    assert (c.gcs.ttc_threshold_s, c.gcs.component_url) == (8.0, "udpout:127.0.0.1:14580")
    with pytest.raises(ConfigError, match="vehicle 1.*max_offset_s must be in"):
        load_config(path, 1)

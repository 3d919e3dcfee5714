"""groundstation.apps.radio_budget: UAVs grouped per radio, packets per second, warnings over budget."""

import dataclasses

import pytest

from groundstation.apps.radio_budget import (
    LOOPBACK,
    USB,
    budget,
    format_budget,
    per_uav_packets_per_s,
    radio_key,
    warnings,
)
from groundstation.config import load_config
from groundstation.core.errors import ConfigError


def with_uris(cfg, uris: dict[str, str | None], **radio):
    uavs = {n: dataclasses.replace(u, uri=uris.get(n, u.uri)) for n, u in cfg.uavs.items()}
    cfg = dataclasses.replace(cfg, uavs=uavs)
    if radio:
        cfg = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, **radio))
    return cfg


@pytest.fixture(scope="module")
def cfg10():
    return load_config(uavs=10)


def test_radio_uris_are_split_into_dongle_channel_and_rate_with_cflibs_default_rate():
    assert radio_key("radio://0/80/2M/E7E7E7E701") == ("0", 80, "2M")
    assert radio_key("radio://1/40/250K") == ("1", 40, "250K")
    assert radio_key("radio://0/80") == ("0", 80, "2M")
    assert radio_key("radio://*/80/2M/E7E7E7E701?rate_limit=100") == ("*", 80, "2M")
    assert radio_key("udp://127.0.0.1:19850") == (LOOPBACK, None, None)
    assert radio_key(None) == (LOOPBACK, None, None)
    assert radio_key("usb://0") == (USB, None, None)


def test_a_malformed_radio_uri_is_a_config_error_naming_it():
    with pytest.raises(ConfigError, match="radio://0/x"):
        radio_key("radio://0/x/2M")
    with pytest.raises(ConfigError, match="channel 200"):
        radio_key("radio://0/200/2M")


def test_one_uav_streams_setpoints_and_keepalive_up_and_state_status_and_echo_down():
    up, down = per_uav_packets_per_s(20.0)
    assert up == pytest.approx(20.0 + 4.0)
    assert down == pytest.approx(20.0 + 5.0 + 4.0)


def test_simulated_uavs_form_one_loopback_group_without_a_limit_or_warnings(cfg10):
    rows = budget(cfg10)
    assert [r.radio for r in rows] == [LOOPBACK]
    assert len(rows[0].uavs) == 10 and not rows[0].limited and rows[0].warnings == ()
    assert rows[0].up_packets_per_s == pytest.approx(10 * 24.0)


def test_uavs_are_grouped_per_radio_channel_and_rate_with_packets_scaling_with_the_setpoint_rate(cfg10):
    cfg = with_uris(
        cfg10,
        {"cf1": "radio://0/80/2M/E7E7E7E701", "cf2": "radio://0/80/2M/E7E7E7E702", "cf3": "radio://1/90/2M/E7E7E7E703"},
    )
    rows = budget(cfg)
    assert [(r.radio, r.channel, r.uavs) for r in rows] == [
        ("0", 80, ("cf1", "cf2")),
        ("1", 90, ("cf3",)),
        (LOOPBACK, None, tuple(f"cf{i}" for i in range(4, 11))),
    ]
    assert rows[0].total_packets_per_s == pytest.approx(2 * 53.0)
    assert rows[0].budget_packets_per_s == 300.0 and rows[0].load_ratio == pytest.approx(106 / 300)
    assert warnings(rows) == []
    fast = budget(dataclasses.replace(cfg, scheduler=dataclasses.replace(cfg.scheduler, rate_hz=50.0)))
    assert fast[0].up_packets_per_s == pytest.approx(2 * 54.0)


def test_a_radio_over_its_budget_is_warned_with_how_many_uavs_fit(cfg10):
    cfg = with_uris(cfg10, {f"cf{i}": f"radio://0/80/2M/E7E7E7E70{i}" for i in range(1, 7)})
    rows = budget(cfg)
    (w,) = warnings(rows)
    assert "radio 0" in w and "6 UAVs" in w and "318" in w and "about 5 UAVs fit" in w
    assert budget(with_uris(cfg, {}, budget_packets_per_s=400.0))[0].warnings == ()


def test_the_budget_is_per_dongle_even_when_it_serves_two_channels(cfg10):
    uris = {f"cf{i}": f"radio://0/{80 if i <= 3 else 84}/2M/E7E7E7E70{i}" for i in range(1, 7)}
    rows = budget(with_uris(cfg10, uris))
    assert [r.channel for r in rows[:2]] == [80, 84]
    assert len(warnings(rows)) == 1 and "6 UAVs" in warnings(rows)[0]


def test_two_dongles_on_adjacent_2m_channels_are_warned_and_two_apart_are_not(cfg10):
    close = budget(with_uris(cfg10, {"cf1": "radio://0/80/2M", "cf2": "radio://1/81/2M"}))
    assert any("interfere" in w for w in warnings(close))
    apart = budget(with_uris(cfg10, {"cf1": "radio://0/80/2M", "cf2": "radio://1/82/2M"}))
    assert warnings(apart) == []


def test_format_budget_prints_one_line_per_group_and_the_warnings(cfg10):
    cfg = with_uris(cfg10, {f"cf{i}": f"radio://0/80/2M/E7E7E7E70{i}" for i in range(1, 7)})
    text = format_budget(budget(cfg))
    lines = text.splitlines()
    assert lines[0].startswith("radio group")
    assert lines[1].startswith("radio 0 ch 80 2M") and "106 %" in lines[1]
    assert lines[2].startswith(LOOPBACK)
    assert lines[3].startswith("WARNING: radio 0")


def test_the_budget_key_is_validated_and_defaults_to_300_per_radio():
    assert load_config().radio.budget_packets_per_s == 300.0
    with pytest.raises(ConfigError, match="budget_packets_per_s"):
        load_config(overrides=["radio.budget_packets_per_s=0"])

import numpy as np
import pytest

from shbmm.scene.rigs import PIE_FRONTAL, get_rig, light_direction, parse_yale_name


def test_light_direction_convention():
    # positive azimuth: the subject's right, image left (-x); positive elevation: above
    assert light_direction(90, 0) == pytest.approx([-1, 0, 0], abs=1e-12)
    assert light_direction(0, 90) == pytest.approx([0, 1, 0], abs=1e-12)
    assert light_direction(0, 0) == pytest.approx([0, 0, 1])


def test_pie_rig():
    rig = get_rig("pie")
    assert {k: v[0] for k, v in rig.poses.items()} == {"frontal": 0, "side": 30, "profile": 60}
    flashes = [k for k, v in rig.illuminations.items() if v.direction is not None]
    assert len(flashes) == 21 and rig.illuminations["f01"].direction is None
    assert len(rig.illuminations) == 22
    assert rig.illuminations[PIE_FRONTAL].angle == pytest.approx(10)
    dirs = np.array([rig.illuminations[k].direction for k in flashes])
    assert (dirs[:, 2] >= -1e-12).all()  # the frontal hemisphere
    assert len(np.unique(dirs.round(6), axis=0)) == 21


def test_room_lights_turn_with_the_camera():
    rig = get_rig("pie")
    d_front, _, _ = rig.lights("frontal", "f04")
    d_prof, _, _ = rig.lights("profile", "f04")
    assert d_prof[0] == pytest.approx(rig.rotation("profile") @ d_front[0])


def test_yale_rig_has_64_lights_and_published_subsets():
    rig = get_rig("yaleb")
    named = [v for v in rig.illuminations.values() if v.direction is not None]
    assert len(named) == 64
    counts = np.bincount([v.subset for v in named], minlength=6)[1:]
    assert counts.tolist() == [7, 12, 12, 14, 19]
    # subsets grow with the angle from the axis (A+-35E+40 is the documented exception)
    for v in named:
        if v.subset <= 2:
            assert v.angle < 26
        if v.subset == 5:
            assert v.angle > 77
    assert parse_yale_name("A-035E+65") == (-35, 65)


def test_bad_names():
    with pytest.raises(ValueError, match="rig"):
        get_rig("feret")
    with pytest.raises(ValueError, match="pose"):
        get_rig("yaleb").rotation("profile")
    with pytest.raises(ValueError, match="illumination"):
        get_rig("pie").lights("frontal", "f99")
    with pytest.raises(ValueError, match="illumination"):
        parse_yale_name("A35E20")


def test_pie_yaw_rig_is_the_pie_flashes_seen_from_seven_yaws():
    pie, yaw = get_rig("pie"), get_rig("pie-yaw")
    assert {p: v[0] for p, v in yaw.poses.items()} == {f"yaw{a:02d}": a for a in range(0, 91, 15)}
    assert list(yaw.illuminations) == list(pie.illuminations)
    for name in ("f04", "f08", "f16"):  # the room's lights: equal to PIE's in the poses both have
        for p_pie, p_yaw in (("frontal", "yaw00"), ("side", "yaw30"), ("profile", "yaw60")):
            a, b = pie.lights(p_pie, name), yaw.lights(p_yaw, name)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]

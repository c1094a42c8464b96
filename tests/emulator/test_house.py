"""The emulator's generator: named houses from one plan, each a valid EnergyPlus input."""

from datetime import date

from service.emulator.house import BRICK_1970, HOUSES, HouseSpec, house_idf


def test_the_houses_are_named_and_the_default_is_the_projects():
    assert set(HOUSES) == {"passive", "brick1970"}
    assert HOUSES["passive"] == HouseSpec()
    assert HOUSES["brick1970"] is BRICK_1970


def test_the_brick_house_is_heavier_leakier_and_has_bigger_radiators():
    passive, brick = HouseSpec(), BRICK_1970
    assert brick.q_max_w > 3 * passive.q_max_w
    assert brick.infiltration_ach > passive.infiltration_ach and brick.heat_recovery == 0.0
    assert brick.envelope.window_u_w_m2k > passive.envelope.window_u_w_m2k
    idf = house_idf(brick, date(2025, 11, 1), date(2025, 11, 2))
    assert "Brick," in idf and "ConcreteDeck," in idf and "WallInsulation" not in idf
    # Every layer of every construction is a material of the envelope.
    names = {m[0] for m in brick.envelope.materials}
    for layers in brick.envelope.constructions.values():
        assert set(layers) <= names


def test_a_house_without_an_envelope_is_the_passive_house():
    idf = house_idf(HouseSpec(), date(2025, 11, 1), date(2025, 11, 2))
    for line in ("WallInsulation,", "Win_U08,", "0.8,"):
        assert line in idf

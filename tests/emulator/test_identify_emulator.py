"""A 3R2C model identified from emulator data predicts the emulated house a day ahead."""

from datetime import date

from service.core.identify import evaluate, identify
from service.emulator.plant import EnergyPlusPlant, emulate, prbs_controller
from tests.support.paths import OSLO_EPW


def test_a_prbs_week_gives_a_model_that_predicts_the_next_week(tmp_path):
    plant = EnergyPlusPlant(OSLO_EPW, date(2025, 11, 23), date(2025, 12, 6), folder=tmp_path)
    try:
        data = emulate(plant, prbs_controller(plant.start_s))
    finally:
        plant.close()
    train, _ = data.split_days(7)
    fit = identify(train, seed=0)
    score = evaluate(fit.params, data, te0_c=fit.fit.te0_c, score_from=len(train))
    print(
        f"24 h-ahead RMSE on the next week: {score['rmse_24h_c']:.3f} K "
        f"(one step {score['rmse_one_step_c']:.3f} K)"
    )
    # Usefully accurate for a day-ahead plan: well under the 4 K width of the band.
    assert score["rmse_24h_c"] < 0.6
    assert score["rmse_one_step_c"] < 0.1

"""Mission phases, green destination sets and the blue-observation policy rows (spec §2)."""
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.state import phase_of

from .helpers import quiet_red, reset, step

# spec §2.2 table, columns in sorted order ADM,CN,INET,OFF,OZA,OZB,PAZ,RZA,RZB
SHOULD_BLOCK = {
    C.ADM: ("100011000",) * 3,
    C.OFF: ("000111000",) * 3,
    C.PAZ: ("000011100",) * 3,
    C.OZA: ("111111101", "111111111", "111111101"),
    C.OZB: ("111111110", "111111110", "111111111"),
    C.RZA: ("000001010", "011011011", "000001011"),
    C.RZB: ("000010001", "000010011", "011011011"),
}


def test_phase_boundaries():
    assert C.phase_lengths(500) == (167, 167, 166)
    assert C.phase_lengths(100) == (34, 33, 33) and C.phase_lengths(101) == (34, 34, 33)
    t = jnp.array([0, 166, 167, 333, 334, 498])
    np.testing.assert_array_equal(phase_of(t), [0, 0, 1, 1, 2, 2])


def test_policy_rows_match_the_original():
    for subnet, rows in SHOULD_BLOCK.items():
        for p in range(3):
            got = "".join(str(int(b)) for b in C.POLICY_SHOULD_BLOCK[p, subnet])
            assert got == rows[p], (C.SUBNET_SHORT[subnet], p, got)


def test_green_destination_sets():
    assert C.GREEN_DEST[1, C.OZA].tolist() == [s == C.OZA for s in range(9)]
    assert set(np.where(C.GREEN_DEST[0, C.RZA])[0]) == {C.RZA, C.PAZ, C.ADM, C.OFF, C.CN, C.OZA, C.RZB}
    for hq in (C.PAZ, C.ADM, C.OFF):  # HQ subnets are not paired with each other
        for p in range(3):
            assert set(np.where(C.GREEN_DEST[p, hq])[0]) == {hq, C.CN, C.RZA, C.RZB}
    assert C.GREEN_DEST[np.arange(3)[:, None], np.arange(9)[None, :], np.arange(9)[None, :]][:, [0, 1, 3, 4, 5, 6, 7, 8]].all()


def test_observation_shows_the_phase_of_the_step_just_taken():
    state, _ = reset(0)
    state = quiet_red(state).replace(t=jnp.int32(166))
    s1, ts1 = step(state)
    assert int(ts1.observation.phase) == 0 and int(ts1.extras.phase) == 0
    s2, ts2 = step(s1)
    assert int(ts2.observation.phase) == 1 and int(ts2.extras.phase) == 1

"""The model-consistency diagnostic's pieces (experiments.studies.model_consistency), hand-computed."""
import chex
import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.training.ppo import lookup_samples
from experiments.studies.model_consistency import cosine_distance


class TestDiagnosticPieces(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_lookup_samples_and_cosine_distance_hand_computed(self):
        latent = jnp.array([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]])
        sample_id = jnp.array([10, 11, 12])
        lookup = self.variant(lookup_samples)
        found, target = lookup(sample_id, jnp.array([12, 99, 10]), latent)
        np.testing.assert_array_equal(np.asarray(found), [True, False, True])
        np.testing.assert_allclose(np.asarray(target), [[3.0, 3.0], [0.0, 0.0], [1.0, 0.0]])
        labels = jnp.array([[True, False], [False, False], [True, True]])  # bool rows stay bool
        _, rows = lookup(sample_id, jnp.array([12, 99, 10]), labels)
        chex.assert_type(rows, bool)
        np.testing.assert_array_equal(np.asarray(rows), [[True, True], [False, False], [True, False]])
        d = self.variant(cosine_distance)(jnp.array([[2.0, 0.0], [1.0, 1.0], [1.0, 0.0]]),
                                          jnp.array([[5.0, 0.0], [-1.0, -1.0], [0.0, 3.0]]))
        np.testing.assert_allclose(np.asarray(d), [0.0, 2.0, 1.0], atol=1e-6)
        # the target carries no gradient to the encoder's latent
        g = jax.grad(lambda z: lookup_samples(sample_id, jnp.array([12, 99, 10]), z)[1].sum())(latent)
        np.testing.assert_array_equal(np.asarray(g), 0.0)

"""Every jraph symbol the project uses works under jit with the pinned JAX (jraph is archived)."""
import jax
import jax.numpy as jnp
import jraph
import numpy as np


def test_jraph_symbols_used_by_the_project_run_under_jit():
    @jax.jit
    def f(data, ids):
        g = jraph.GraphsTuple(nodes={"x": data}, edges=None, senders=ids, receivers=ids, globals=None,
                              n_node=jnp.array([4]), n_edge=jnp.array([4]))
        return (jraph.segment_sum(g.nodes["x"], g.receivers, 3), jraph.segment_max(g.nodes["x"], g.receivers, 3))

    s, m = f(jnp.array([[1.0], [2.0], [3.0], [4.0]]), jnp.array([0, 0, 2, 2]))
    np.testing.assert_allclose(np.asarray(s)[:, 0], [3.0, 0.0, 7.0])
    np.testing.assert_allclose(np.asarray(m)[[0, 2], 0], [2.0, 4.0])


def test_no_removed_jax_aliases_in_the_project():
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1] / "acdzero_jax"
    banned = re.compile(r"jax\.tree_map|jraph\.zero_out_padding|with_zero_out_padding_outputs|"
                        r"get_fully_connected_graph|optax\.global_norm")
    offenders = [str(p) for p in root.rglob("*.py") if banned.search(p.read_text())]
    assert not offenders, offenders

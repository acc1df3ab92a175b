import numpy as np
from numpy.testing import assert_allclose

from ajcli.freqresp import TransferFunction, siso_response


def direct(a, b, c, s, d=0.0):
    return np.array([c @ np.linalg.solve(si * np.eye(a.shape[0]) - a, b) + d for si in s])


def test_modal_form_equals_direct_solves():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(6, 6)) - 3 * np.eye(6)
    b, c = rng.normal(size=6), rng.normal(size=6)
    s = 1j * np.geomspace(0.01, 100, 50)
    tf = TransferFunction(a, b, c, 0.5)
    assert tf.modal is not None
    assert_allclose(tf(s), direct(a, b, c, s, 0.5), rtol=1e-10)
    assert_allclose(siso_response(a, b, c, s), direct(a, b, c, s), rtol=1e-10)


def test_delay_chain_falls_back_to_solves():
    """A chain of unit delays is a Jordan block: no trustworthy modal form."""
    n = 6
    a = np.diag(np.ones(n - 1), -1)
    b = np.eye(n)[0]
    c = np.eye(n)[-1]
    z = np.exp(1j * np.linspace(0.1, 3.0, 20))
    tf = TransferFunction(a, b, c)
    assert tf.modal is None
    assert_allclose(tf(z), z ** -n, rtol=1e-12)


def test_static_gain():
    assert_allclose(TransferFunction(np.zeros((0, 0)), [], [], 2.0)(np.array([1j, 2j])), [2.0, 2.0])

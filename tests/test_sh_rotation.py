import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import unittest  # noqa: E402

import numpy as np  # noqa: E402


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


rz = sh.rotation_z


def make_rotations():
    """Random rotations plus gimbal-lock-ish and degenerate cases."""
    rots = {f"random{i}": sh.random_rotation(i) for i in range(4)}
    rots.update({
        "identity": np.eye(3), "z0": rz(0.0), "z_pi": rz(np.pi), "z_tiny": rz(1e-12),
        "z_minus_tiny": rz(-3e-9), "x_pi": rx(np.pi), "y_pi": ry(np.pi),
        "zyz_beta_tiny": rz(0.7) @ ry(1e-9) @ rz(-1.9), "zyz_beta_pi": rz(2.1) @ ry(np.pi - 1e-10) @ rz(0.4),
        "x90": rx(np.pi / 2), "y_minus90": ry(-np.pi / 2),
    })
    return rots


class TestRotationDefinition(unittest.TestCase):
    def test_basis_relation(self):
        """basis(R v) = D(R) basis(v) (row form: basis(v @ R.T) = basis(v) @ D.T)."""
        v = random_dirs(60, seed=1)
        for order in (1, 2, 3, 9, 16):
            for name, R in make_rotations().items():
                with self.subTest(order=order, R=name):
                    D = sh.rotation(R, order)
                    np.testing.assert_allclose(sh.basis(v @ R.T, order), sh.basis(v, order) @ D.T,
                                               rtol=0, atol=1e-10)

    def test_environment_semantics(self):
        """D @ c are the coefficients of g(w) = f(R^T w): compare pointwise."""
        rng = np.random.default_rng(2)
        order = 6
        c = rng.normal(size=(order * order, 2))
        w = random_dirs(100, seed=3)
        for name, R in make_rotations().items():
            with self.subTest(R=name):
                g = sh.evaluate(sh.rotation(R, order) @ c, w)
                np.testing.assert_allclose(g, sh.evaluate(c, w @ R), atol=1e-11)  # w @ R = R^T w

    def test_sun_moves_with_rotation(self):
        c = sh.basis([1, 0, 0], 3)[0]  # projected delta light at +X
        g = sh.rotation(rz(np.pi / 2), 3) @ c
        np.testing.assert_allclose(g, sh.basis([0, 1, 0], 3)[0], atol=1e-14)  # now at +Y

    def test_z_rotation_closed_form(self):
        order, a = 8, 0.37
        D = sh.rotation(rz(a), order)
        ref = np.zeros_like(D)
        for l in range(order):
            b = l * l + l
            ref[b, b] = 1
            for m in range(1, l + 1):
                ref[b + m, b + m] = ref[b - m, b - m] = np.cos(m * a)
                ref[b - m, b + m] = np.sin(m * a)
                ref[b + m, b - m] = -np.sin(m * a)
        np.testing.assert_allclose(D, ref, atol=1e-13)

    def test_homomorphism_and_orthogonality(self):
        rots = list(make_rotations().items())
        for order in (3, 9, 16):
            for (n1, R1), (n2, R2) in zip(rots, rots[3:] + rots[:3]):
                with self.subTest(order=order, R1=n1, R2=n2):
                    D1, D2 = sh.rotation(R1, order), sh.rotation(R2, order)
                    np.testing.assert_allclose(sh.rotation(R1 @ R2, order), D1 @ D2, rtol=0, atol=1e-10)
                    np.testing.assert_allclose(D1 @ D1.T, np.eye(order * order), atol=1e-12)
                    np.testing.assert_allclose(sh.rotation(R1.T, order), D1.T, atol=1e-12)

    def test_block_diagonal(self):
        order = 6
        D = sh.rotation(sh.random_rotation(9), order)
        l = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
        self.assertTrue(np.all(D[l[:, None] != l[None, :]] == 0.0))
        self.assertEqual(D[0, 0], 1.0)

    def test_high_order_consistency(self):
        R = sh.random_rotation(11)
        v = random_dirs(10, seed=12)
        order = 33
        D = sh.rotation(R, order)
        np.testing.assert_allclose(sh.basis(v @ R.T, order), sh.basis(v, order) @ D.T, atol=1e-10)


class TestRotateMaps(unittest.TestCase):
    def test_rotating_projection_equals_projecting_rotated_map(self):
        rng = np.random.default_rng(5)
        order, H, W = 5, 20, 40
        c = rng.normal(size=(order * order, 3))
        d = sh.equirect_directions(H, W).reshape(-1, 3)
        for name, R in list(make_rotations().items())[:6]:
            with self.subTest(R=name):
                f_map = sh.evaluate(c, d).reshape(H, W, 3)
                g_map = sh.evaluate(c, d @ R).reshape(H, W, 3)  # g(w) = f(R^T w)
                lhs = sh.rotation(R, order) @ sh.project_equirect(f_map, order)
                np.testing.assert_allclose(sh.project_equirect(g_map, order), lhs, atol=1e-11)
                np.testing.assert_allclose(sh.rotate(c, R), sh.rotation(R, order) @ c, atol=0)


class TestRotationInput(unittest.TestCase):
    def test_reorthonormalization(self):
        R = sh.random_rotation(7)
        noisy = R + 5e-5 * np.random.default_rng(8).normal(size=(3, 3))
        self.assertGreater(np.abs(noisy.T @ noisy - np.eye(3)).max(), 1e-5)
        D = sh.rotation(noisy, 6)
        np.testing.assert_allclose(D @ D.T, np.eye(36), atol=1e-12)
        self.assertLess(np.abs(D - sh.rotation(R, 6)).max(), 1e-2)
        Rc = sh.check_rotation(noisy)
        np.testing.assert_allclose(Rc.T @ Rc, np.eye(3), atol=1e-14)
        self.assertAlmostEqual(np.linalg.det(Rc), 1.0, delta=1e-14)
        # the repaired matrix gives exactly the D of its orthonormal projection
        v = random_dirs(10)
        np.testing.assert_allclose(sh.basis(v @ Rc.T, 6), sh.basis(v, 6) @ D.T, atol=1e-12)

    def test_rejections(self):
        R = sh.random_rotation(3)
        cases = {
            "reflection": np.diag([1.0, 1.0, -1.0]),
            "point_reflection": -np.eye(3),
            "reflected_rotation": R @ np.diag([-1.0, 1, 1]),
            "scaled": 1.1 * R,
            "sheared": R + np.array([[0, 0.05, 0], [0, 0, 0], [0, 0, 0]]),
            "nan": np.where(np.eye(3) > 0, np.nan, 0.0),
            "inf": np.diag([np.inf, 1, 1]),
            "shape": np.eye(4),
        }
        for name, M in cases.items():
            with self.subTest(case=name):
                with self.assertRaises(ValueError):
                    sh.rotation(M, 3)
        with self.assertRaisesRegex(ValueError, "reflection"):
            sh.rotation(-np.eye(3), 3)
        with self.assertRaisesRegex(ValueError, "orthonormal"):
            sh.rotation(2 * np.eye(3), 3)
        with self.assertRaisesRegex(ValueError, "non-finite"):
            sh.rotation(cases["nan"], 3)


if __name__ == "__main__":
    unittest.main()

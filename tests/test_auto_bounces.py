"""Automatic bounces (#35): Interreflected bakes bounce until the light still to come is under the error budget
(``bake.transfer.bounce.Settle``: the geometric tail of the bounces' changes), the count reported like the automatic order;
checked on a white room lit through a skylight against a converged Cycles reference (64 diffuse bounces), and the
stop's estimate of what it leaves out against the same bake run to 64 bounces."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
from test_robustness_support import reported
from test_shading import constant_sky


def _drain(steps):
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return np.array(stop.value)


class SettleTest(unittest.TestCase):
    """``bounce.Settle`` on random gather systems (row sums 0.45 and 0.9: fast and slow convergence), on every
    bounce over the full entries and on the patches' system: it stops where the light still to come is under the
    budget, and its estimate of that light is within a quarter of the truth (a 400-bounce run)."""

    @classmethod
    def setUpClass(cls):
        cls.bounce = harness.addon_module('bake.transfer.bounce')

    def system(self, gain, V=300, per_row=12, seed=1):
        rng = np.random.default_rng(seed)
        rows = np.repeat(np.arange(V), per_row)
        cols = rng.integers(0, V, rows.size)
        w = rng.uniform(0.0, 2 * gain / per_row, (rows.size, 3))
        return np.abs(rng.standard_normal((V, 5))), [(rows, cols, w, 0.5 * w)]

    def test_stops_under_the_budget_with_a_true_estimate(self):
        B = self.bounce
        for gain in (0.45, 0.9):
            T0, entries = self.system(gain)
            exact = _drain(B.bounce_steps(T0, entries, 400))
            for nodes in (None, np.arange(len(T0))):
                for budget in (0.05, 0.01):
                    settle = B.Settle(budget, range(5))
                    X = _drain(B.bounce_steps(T0, entries, 200, None, nodes, settle))
                    true = (np.sqrt(np.mean((X - exact) ** 2, axis=0)) / np.sqrt(np.mean(exact ** 2, axis=0))).max()
                    with self.subTest(gain=gain, patches=nodes is not None, budget=budget):
                        self.assertLess(true, budget)
                        self.assertLess(abs(settle.remaining - true), 0.25 * true)
                        self.assertGreater(settle.bounces, 2)
                        fewer = _drain(B.bounce_steps(T0, entries, settle.bounces - 1))      # one bounce less
                        err = (np.sqrt(np.mean((fewer - exact) ** 2, axis=0))
                               / np.sqrt(np.mean(exact ** 2, axis=0))).max()
                        self.assertGreater(err, 0.8 * budget)

    def test_each_receiver_judged_by_its_own_light(self):
        """A bright receiver that bounces little light (a sunlit floor) and a dim one lit only by what reaches it
        from the other and then bounces within it, slowly converging (a wall facing the window): judged over all
        rows the stop leaves most of the dim receiver's light out; judged per receiver (``owner``) it is under the
        budget, on every bounce over the rows and on the patches' system (against that system run to the end)."""
        B = self.bounce
        rng = np.random.default_rng(7)
        V, per = 300, 12
        rows = np.repeat(np.arange(V), per)
        bright = rows < 150
        from_bright = bright | (rng.random(rows.size) < 0.02)           # the dim rows mostly gather the dim
        cols = np.where(from_bright, rng.integers(0, 150, rows.size), rng.integers(150, V, rows.size))
        w = np.where(bright[:, None], rng.uniform(0.0, 0.1 / per, (rows.size, 3)),
                     rng.uniform(0.0, 1.9 / per, (rows.size, 3)))
        T0 = np.zeros((V, 3))
        T0[:150] = 10.0 + 10.0 * rng.random((150, 3))
        entries = [(rows, cols, w, 0.5 * w)]
        owner = (np.arange(V) >= 150).astype(np.int64)
        for nodes in (None, np.arange(V) // 2):
            exact = _drain(B.bounce_steps(T0, entries, 800, None, nodes))

            def dim_error(X):
                e, x = X[150:] - exact[150:], exact[150:]
                return (np.sqrt(np.mean(e ** 2, axis=0)) / np.sqrt(np.mean(x ** 2, axis=0))).max()
            with self.subTest(patches=nodes is not None):
                overall = B.Settle(0.02, range(3))
                X = _drain(B.bounce_steps(T0, entries, 200, None, nodes, overall))
                self.assertGreater(dim_error(X), 0.5)
                each = B.Settle(0.02, range(3), owner)
                Y = _drain(B.bounce_steps(T0, entries, 200, None, nodes, each))
                self.assertLess(dim_error(Y), 0.02)
                self.assertGreater(each.bounces, 10 * overall.bounces)
                self.assertLess(abs(each.remaining - dim_error(Y)), 0.25 * dim_error(Y))

    def test_smooth_once_on_the_last_bounce(self):
        """The denoise hook sees the last bounce only, whichever bounce the stop makes last."""
        B = self.bounce
        T0, entries = self.system(0.45)
        seen = []

        def smooth(b, G, M):
            seen.append(b)
            return G
        settle = B.Settle(0.02, range(5))
        _drain(B.bounce_steps(T0, entries, 50, smooth, None, settle))
        self.assertEqual(seen, [settle.bounces])

    def test_nothing_to_bounce_stops_after_one(self):
        B = self.bounce
        T0, [(rows, cols, w, w2)] = self.system(0.45)
        settle = B.Settle(0.02, range(5))
        X = _drain(B.bounce_steps(T0, [(rows, cols, 0 * w, 0 * w2)], 50, None, None, settle))
        self.assertEqual(settle.bounces, 1)
        np.testing.assert_allclose(X[:, 0], T0)


def skylight_room(b, name="Room", size=4.0, cuts=11, albedo=0.8, hole=9):
    """A closed white room (normals in) whose ceiling has a skylight of ``hole`` quads (1 square metre): most of its
    light is bounced many times."""
    import bmesh
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=size)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)
    bmesh.ops.reverse_faces(bm, faces=bm.faces[:])
    top = [f for f in bm.faces if f.calc_center_median().z > size / 2 - 1e-3]
    near = sorted(top, key=lambda f: (f.calc_center_median().x - 0.6) ** 2 + (f.calc_center_median().y + 0.3) ** 2)
    bmesh.ops.delete(bm, geom=near[:hole], context='FACES')
    me = b.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    return sup.link(b.data.objects.new(name, me), sup.diffuse_material(name, (albedo,) * 3))


class SkylightRoomTest(unittest.TestCase):
    """The room bounces 16 times on its own (the light still to come 1.9%, and our own 64 bounces add 1.9%), within
    5% of converged Cycles in its mean and 8% per vertex (measured 3.9% and 6.1% on 5.0.1: the 1.9% left out, and
    about 2% from the coarse mesh, 1.2% at twice its density), where the panel's former 2 bounces are half the light."""

    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        constant_sky(self.b, 1.0, order=3)
        self.room = skylight_room(self.b)
        self.b.context.view_layer.update()
        self.storage = harness.addon_module("bake.store.vertex_store")

    def bake(self, bounces):
        sup.select_only([self.room])
        result, text = reported(self.b.ops.prt.bake_transfer, mode='INTERREFLECTED', order=3, samples=1024,
                                adaptive=False, bounces=bounces, target='VERTICES')
        self.assertEqual(result, {'FINISHED'}, text)
        return sup.prt_lighting(self.room), self.storage.read_meta(self.room.data), text

    def test_against_converged_cycles(self):
        ref = sup.cycles_bake(self.room, samples=2048, passes={'DIRECT', 'INDIRECT'}, diffuse_bounces=64)
        auto, meta, text = self.bake(-1)
        n, rest = int(meta["bounces"]), float(meta["bounce_remaining"])
        self.assertIn(f"automatic bounces: {n} (budget 2%, light still to come {rest:.2f}%)", text)
        self.assertEqual(int(meta["auto_bounces"]), 1)
        self.assertGreaterEqual(n, 10)
        self.assertLess(rest, 2.0)
        converged, _m, _t = self.bake(64)
        left = 1.0 - auto.mean() / converged.mean()
        two, _m, _t = self.bake(2)
        mean_err, rms = abs(auto.mean() / ref.mean() - 1.0), sup.rel_rms(auto, ref)
        print(f"\nskylight room: {n} automatic bounces (estimated still to come {rest:.2f}%, our 64 bounces add "
              f"{100 * left:.2f}%); against Cycles 64 bounces: mean {100 * mean_err:.2f}%, per vertex "
              f"{100 * rms:.2f}%; "
              f"2 bounces: mean {100 * (1 - two.mean() / ref.mean()):.1f}% low")
        self.assertLess(abs(left - rest / 100.0), 0.5 * rest / 100.0)
        self.assertLess(mean_err, 0.05)
        self.assertLess(rms, 0.08)
        self.assertLess(two.mean(), 0.6 * ref.mean())


class BesideABrightGroundTest(unittest.TestCase):
    """The skylight room baked together with a ground under the open sky beside it (its light all direct: nothing
    to bounce, and more vertices than the room's): judged over all rows the ground's light would hide the room's
    (a few bounces); judged per receiver the room still bounces 10 times or more, as alone."""

    setUp = SkylightRoomTest.setUp

    def test_judged_by_its_own_light(self):
        ground = sup.grid("Ground", size=6.0, cuts=70, location=(8.0, 0.0, -2.0))
        ground.data.materials.append(sup.diffuse_material("Ground", (0.8, 0.8, 0.8)))
        sup.select_only([self.room, ground])
        result, text = reported(self.b.ops.prt.bake_transfer, mode='INTERREFLECTED', order=3, samples=256,
                                adaptive=False, bounces=-1, target='VERTICES')
        self.assertEqual(result, {'FINISHED'}, text)
        self.assertGreater(len(ground.data.vertices), 2 * len(self.room.data.vertices))
        meta = self.storage.read_meta(self.room.data)
        self.assertGreaterEqual(int(meta["bounces"]), 10, text)
        self.assertLess(float(meta["bounce_remaining"]), 2.0)


class AutoBouncesSettingsTest(unittest.TestCase):
    """The panel's Auto Bounces (on by default) reaches the operator as -1; the presets set it."""

    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = harness.reset()
        self.props = harness.addon_module("bake.state.props")

    def test_default_and_presets(self):
        s = self.scene.prt
        self.assertTrue(s.bake_auto_bounces)
        self.assertEqual(self.props.bake_operator_values(s)["bounces"], -1)
        self.assertEqual(self.b.ops.prt.bake_preset(preset='DRAFT'), {'FINISHED'})
        self.assertFalse(s.bake_auto_bounces)
        self.assertEqual(self.props.bake_operator_values(s)["bounces"], 1)
        self.assertEqual(self.b.ops.prt.bake_preset(preset='FINAL'), {'FINISHED'})
        self.assertTrue(s.bake_auto_bounces)

    def test_bad_bounces_are_refused(self):
        settings = harness.addon_module("bake.transfer.settings")
        with self.assertRaisesRegex(settings.BakeError, "Bounces must be 0 or more"):
            settings.BakeSettings(mode='INTERREFLECTED', bounces=-2).validate()


if __name__ == "__main__":
    unittest.main()

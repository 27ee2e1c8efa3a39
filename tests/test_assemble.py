"""Model assembly: a CG model from real estimates (BI and FM of a Groot–Warren fluid, the
Green–Kubo friction of its pair forces) that saves and loads with its provenance, runs in the
engine at the right temperature, honours the friction variants and scale, and refuses friction
tables a DPD model cannot use."""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.analysis import RadialDistribution
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators import (
    ForceMatching,
    GreenKuboFriction,
    PairFriction,
    assemble_model,
    boltzmann_inversion,
    fit_friction,
)
from mzdpd.io.h5md import PairForceSeries
from mzdpd.model import (
    CGModel,
    TabulatedFriction,
    WeightFriction,
)

A, RC, KT, DT, MASS = 25.0, 1.0, 1.0, 0.01, 1.0
GAMMA_PAR, GAMMA_PERP = 4.5, 2.0


pytestmark = pytest.mark.usefixtures("one_numba_thread")


@pytest.fixture(scope="module")
def fluid():
    """~3 s: 192 GW beads (ρ = 3, 4 nm box, γ∥ = 4.5, γ⊥ = 2.0, vv at Δt = 0.01 ps), 300
    steps recording positions, bead forces and the applied pair forces every step; from them
    the RDF, a Boltzmann inversion, a force matching and a Green–Kubo friction (cutoff 1 nm)."""
    model = gw_model(GAMMA_PAR, GAMMA_PERP)
    engine = DPDEngine(model, integrator="vv", dt=DT, kT=KT, seed=7)
    warm = engine.run(State.random(model, [192], 4.0, KT, 2), 200).state
    rec = {"step": [], "pairs": [], "forces": [], "r": [], "pos": [], "f": []}

    class Recorder:
        interval = 1

        def sample(self, state):
            f = engine.current_forces()
            half_kicked = state.velocities - 0.5 * DT * f / MASS
            pairs, forces, r = engine.pair_forces(state, step=state.step, velocities=half_kicked)
            for k, v in zip(
                ("step", "pairs", "forces", "r", "pos", "f"),
                (state.step, pairs, forces, r, state.positions.copy(), f),
                strict=True,
            ):
                rec[k].append(v)

    engine.run(warm, 300, samplers=[Recorder()])
    steps = np.asarray(rec["step"], dtype=np.int64)
    offset = np.zeros(steps.size + 1, dtype=np.int64)
    np.cumsum([len(p) for p in rec["pairs"]], out=offset[1:])
    series = PairForceSeries(
        steps,
        steps * DT,
        offset,
        np.concatenate(rec["pairs"]),
        np.concatenate(rec["forces"]),
        np.concatenate(rec["r"]),
        {},
    )
    positions, box = np.array(rec["pos"]), warm.box.copy()
    types = np.zeros(192, dtype=np.int64)
    rdf = RadialDistribution(1, 1.5, 30)
    fm = ForceMatching(("A",), RC, 12)
    for t in range(positions.shape[0]):
        rdf.accumulate(positions[t], box, types)
        fm.accumulate(positions[t], box, types, rec["f"][t])
    res = rdf.result(5)
    gk = GreenKuboFriction(RC, 10, KT, 10)
    gk.accumulate(series, positions, box)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # g(1 nm) = 1.06 and near-r_c GK bins are expected
        bi = boltzmann_inversion(res.r, res.g[0, 0], res.g_error[0, 0], KT, cutoff=RC)
        fm_result = fm.solve(5)
        friction = gk.compute(fit="weight", warn=False)
        spline = gk.compute(fit="spline", warn=False)
    return {"bi": bi, "fm": fm_result, "gk": friction, "gk_spline": spline, "state": warm}


def test_assembled_model_saves_loads_and_runs_at_temperature(fluid, tmp_path):
    source = tmp_path / "cg.h5md"
    source.write_bytes(b"the trajectory the estimates came from")
    caller = {"scene": "unit", "config": {"estimate": {"potential": "bi"}}, "keys": ("a", "b")}
    settings = {"rdf": {"bins": 30, "r_max": 1.5}, "friction": {"bins": 10, "max_lag": 10}}
    model = assemble_model(
        fluid["bi"],
        MASS,
        bead_types="A",
        friction=fluid["gk"],
        estimator_settings=settings,
        provenance=caller,
        input_files={"cg_trajectory": source},
    )
    prov = model.provenance
    assert prov["scene"] == "unit" and prov["keys"] == ["a", "b"]  # the caller's, in JSON types
    asm = prov["assembly"]
    assert asm["potential_route"] == "bi"
    assert asm["pairs"]["A-A"]["friction"]["source"] == "green_kubo"
    assert asm["estimators"] == settings
    sha = hashlib.sha256(source.read_bytes()).hexdigest()
    assert asm["input_files"]["cg_trajectory"]["sha256"] == sha
    gk_fit = asm["pairs"]["A-A"]["friction"]["green_kubo"]["fit_parallel"]
    assert gk_fit["gamma0"] == pytest.approx(fluid["gk"].fit_parallel.gamma0)

    path = model.save(tmp_path / "model.h5")
    loaded = CGModel.load(path)
    assert loaded.provenance == model.provenance
    t0, t1 = model.tabulate(501), loaded.tabulate(501)
    for name in ("force", "energy", "friction_parallel", "friction_perpendicular"):
        np.testing.assert_array_equal(getattr(t0, name), getattr(t1, name))

    # the Green–Kubo friction of the engine's own fluid comes back as the engine's γ(r)
    pair = loaded.pair("A", "A")
    r = np.array([0.3, 0.5, 0.7])
    for term, gamma0 in ((pair.friction_parallel, GAMMA_PAR), (pair.friction_perpendicular, 2.0)):
        np.testing.assert_allclose(term.friction(r, RC), gamma0 * (1 - r) ** 2, rtol=0.2)
    # the model is a working DPD model: the BI fluid holds k_BT with the estimated friction
    engine = DPDEngine(loaded, integrator="vv", dt=DT, kT=KT, seed=3)
    run = engine.run(fluid["state"], 400, thermo_interval=10)
    kt = np.asarray(run.thermo.kT_kinetic)[10:]
    assert abs(kt.mean() / KT - 1) < 0.04, kt.mean()
    # f = −dU/dr of the table is the model's force
    np.testing.assert_allclose(
        pair.conservative.force(fluid["bi"].r[:-1], RC), fluid["bi"].force[:-1], atol=1e-12
    )


def test_variants_and_scale(fluid):
    full = assemble_model(fluid["fm"], MASS, friction=fluid["gk_spline"])
    radial = assemble_model(fluid["fm"], MASS, friction=fluid["gk_spline"], variant="radial")
    scaled = assemble_model(fluid["fm"], MASS, friction=fluid["gk_spline"], friction_scale=2.0)
    assert full.provenance["assembly"]["potential_route"] == "fm"
    assert full.provenance["assembly"]["route_details"]["fm"]["n_frames"] == 300
    t_full, t_rad, t_sc = full.tabulate(201), radial.tabulate(201), scaled.tabulate(201)
    assert full.has_friction_perpendicular and np.any(t_full.friction_perpendicular > 0)
    assert not radial.has_friction_perpendicular and t_rad.friction_perpendicular is None
    np.testing.assert_array_equal(t_rad.friction_parallel, t_full.friction_parallel)
    np.testing.assert_allclose(t_sc.friction_parallel, 2 * t_full.friction_parallel)
    np.testing.assert_allclose(t_sc.friction_perpendicular, 2 * t_full.friction_perpendicular)
    # the spline friction vanishes at r_c and is not negative
    for t in (t_full.friction_parallel, t_full.friction_perpendicular):
        assert abs(t[0, 200]) < 1e-12 and np.all(t >= 0.0)
    # the radial model runs: γ⊥ = 0 leaves a working thermostat
    engine = DPDEngine(radial, integrator="shardlow", dt=DT, kT=KT, seed=4)
    run = engine.run(fluid["state"], 200, thermo_interval=10)
    assert abs(np.mean(run.thermo.kT_kinetic[5:]) - KT) < 0.06
    # no friction at all, and a given constant in the weight form
    none = assemble_model(fluid["bi"], MASS, bead_types=("A",))
    given = assemble_model(
        fluid["bi"], MASS, bead_types=("A",), friction=PairFriction(3.0, 1.0), friction_scale=0.5
    )
    assert not none.has_friction
    assert none.provenance["assembly"]["friction"]["sources"] == ["none"]
    p = given.pair("A", "A")
    assert p.friction_parallel == WeightFriction(1.5) and p.friction_perpendicular.gamma == 0.5


def test_two_types_from_a_mapping_run_in_the_engine(fluid):
    """One table per unordered pair (either key order) and a friction mapping."""
    bi = fluid["bi"]
    tables = {("A", "A"): bi, ("B", "A"): bi, ("B", "B"): bi}
    friction = {("A", "A"): fluid["gk"], ("A", "B"): 4.5, ("B", "B"): None}
    model = assemble_model(tables, (1.0, 2.0), bead_types=("A", "B"), friction=friction)
    assert [p.name for p in model.pairs] == ["A-A", "A-B", "B-B"]
    assert model.masses == (1.0, 2.0)
    assert model.pair("B", "B").friction_parallel is None
    sources = {k: v["friction"]["source"] for k, v in model.provenance["assembly"]["pairs"].items()}
    assert sources == {"A-A": "green_kubo", "A-B": "given", "B-B": "none"}
    state = State.random(model, [96, 96], 4.0, KT, 5)
    engine = DPDEngine(model, integrator="shardlow", dt=DT, kT=KT, seed=5)
    run = engine.run(state, 100)
    assert np.all(np.isfinite(run.state.positions))
    with pytest.raises(ValueError, match=r"no potential for pairs \['A-B'\]"):
        assemble_model({("A", "A"): bi, ("B", "B"): bi}, 1.0, bead_types=("A", "B"))
    with pytest.raises(ValueError, match="no entry for pair A-B"):
        assemble_model(tables, 1.0, bead_types=("A", "B"), friction={("A", "A"): 1.0})


def test_bad_friction_tables_are_refused_naming_the_pair(fluid):
    bi = fluid["bi"]
    r = np.linspace(0.0, RC, 11)
    good = GAMMA_PAR * (1 - r) ** 2
    nan = good.copy()
    nan[3] = np.nan
    cases = [
        ((r, nan), "pair A-A: the friction_parallel table holds NaN"),
        ((r[:-2], good[:-2]), "short of the pair cutoff"),
        ((r, good + 0.1), "does not vanish at the cutoff"),
        ((r, good - 0.5), "is negative"),
    ]
    for table, message in cases:
        with pytest.raises(ValueError, match=message):
            assemble_model(bi, MASS, bead_types="A", friction=PairFriction(table))
        with pytest.raises(
            ValueError, match=message.replace("friction_parallel", "friction_perpendicular")
        ):
            assemble_model(bi, MASS, bead_types="A", friction=PairFriction(good_table(), table))
    # a transverse table that is bad is irrelevant to the radial variant
    assemble_model(bi, MASS, bead_types="A", friction=PairFriction(1.0, (r, nan)), variant="radial")
    # a TabulatedFriction that ends short of r_c is refused too; a good one is kept as given
    with pytest.raises(ValueError, match="short of the pair cutoff"):
        assemble_model(bi, MASS, bead_types="A", friction=TabulatedFriction(r[:-1], good[:-1]))
    model = assemble_model(bi, MASS, bead_types="A", friction=TabulatedFriction(r, good))
    np.testing.assert_allclose(
        model.pair("A", "A").friction_parallel.friction(r, RC)[:-1], good[:-1]
    )
    # a Green–Kubo fit or result made with another cutoff than the pair's
    gk = fluid["gk"]
    ok = np.isfinite(gk.friction_parallel) & (gk.friction_parallel > 0)
    fit = fit_friction(gk.r_mean[ok], gk.friction_parallel[ok], gk.friction_parallel_error[ok], RC)
    with pytest.raises(ValueError, match="beyond the pair cutoff"):
        assemble_model(_bi_with_cutoff(fluid, 0.4), MASS, bead_types="A", friction=fit)
    with pytest.raises(ValueError, match="estimated with cutoff 1 nm"):
        assemble_model(_bi_with_cutoff(fluid, 0.9), MASS, bead_types="A", friction=gk)
    with pytest.raises(ValueError, match="variant"):
        assemble_model(bi, MASS, bead_types="A", friction=1.0, variant="transverse")
    with pytest.raises(ValueError, match="friction_scale"):
        assemble_model(bi, MASS, bead_types="A", friction=1.0, friction_scale=-1.0)
    with pytest.raises(ValueError, match="already has an 'assembly'"):
        assemble_model(bi, MASS, bead_types="A", provenance={"assembly": {}})


def good_table():
    r = np.linspace(0.0, RC, 11)
    return r, GAMMA_PERP * (1 - r) ** 2


def _bi_with_cutoff(fluid, cutoff):
    bi = fluid["bi"]
    keep = bi.r < cutoff
    r = np.append(bi.r[keep], cutoff)
    return type(bi)(
        r=r,
        potential=np.interp(r, bi.r, bi.potential) - np.interp(cutoff, bi.r, bi.potential),
        force=np.interp(r, bi.r, bi.force),
        valid_from=bi.valid_from,
        cutoff=cutoff,
        method=bi.method,
        notes=(),
        warnings=(),
    )


def test_friction_file_passes_the_green_kubo_weight_form_on(fluid, tmp_path):
    """friction.h5 -> model -> exporters: a Green–Kubo weight fit reaches the model file as its
    own (γ₀, s), the same friction as assembling the result in memory, and the exporters' weight
    form is those parameters (no refit); a spline fit arrives as its table; a friction file
    written before the parameters were stored still loads, as its 201-point tables."""
    import h5py

    from mzdpd.model.friction_fit import fit_model_friction
    from mzdpd.pipeline.stages.common import (
        FRICTION_WEIGHT_ATTRS,
        load_friction_terms,
        save_friction_fits,
    )

    gk, spline = fluid["gk"], fluid["gk_spline"]
    assert gk.fit_parallel is not None and gk.fit_perpendicular is not None
    path = tmp_path / "friction.h5"
    with h5py.File(path, "w") as f:
        save_friction_fits(f, RC, gk.fit_parallel, gk.fit_perpendicular)
    par, perp = load_friction_terms(path)
    for term, fit in ((par, gk.fit_parallel), (perp, gk.fit_perpendicular)):
        assert isinstance(term, WeightFriction)
        assert (term.gamma, term.exponent) == (fit.term.gamma, fit.term.exponent)
    with h5py.File(path, "r") as f:
        assert f["fit_parallel"].attrs["gamma0_error"] == gk.fit_parallel.gamma0_error

    from_file = assemble_model(fluid["bi"], MASS, bead_types="A", friction=PairFriction(par, perp))
    from_file.save(tmp_path / "model.h5")
    loaded = CGModel.load(tmp_path / "model.h5").pair("A", "A")
    in_memory = assemble_model(fluid["bi"], MASS, bead_types="A", friction=gk).pair("A", "A")
    r = np.linspace(0.0, RC, 101)
    for which in ("friction_parallel", "friction_perpendicular"):
        np.testing.assert_array_equal(
            getattr(loaded, which).friction(r, RC), getattr(in_memory, which).friction(r, RC)
        )
    (fits,) = fit_model_friction(CGModel.load(tmp_path / "model.h5"))
    assert (fits.parallel.gamma, fits.parallel.exponent) == (par.gamma, par.exponent)
    assert (fits.perpendicular.gamma, fits.perpendicular.exponent) == (perp.gamma, perp.exponent)
    assert fits.parallel.rms_error == 0.0 and fits.parallel.relative_error == 0.0
    # OpenMM's fixed s = 2 is a fit (unless the estimate's s is 2), with its error reported
    (fixed,) = fit_model_friction(CGModel.load(tmp_path / "model.h5"), exponent_parallel=2.0)
    assert fixed.parallel.exponent == 2.0
    assert (fixed.parallel.relative_error > 0.0) == (par.exponent != 2.0)

    # a file of the previous format (no parameters): the tables, equal to the form on the grid
    with h5py.File(path, "a") as f:
        for which in ("fit_parallel", "fit_perpendicular"):
            for name in FRICTION_WEIGHT_ATTRS:
                del f[which].attrs[name]
    old_par, old_perp = load_friction_terms(path)
    assert isinstance(old_par, TabulatedFriction) and isinstance(old_perp, TabulatedFriction)
    np.testing.assert_allclose(old_par.friction(r, RC), par.friction(r, RC), rtol=1e-12)

    # a spline fit is a table: passed on as that table
    with h5py.File(tmp_path / "spline.h5", "w") as f:
        save_friction_fits(f, RC, spline.fit_parallel, None)
    sp_par, sp_perp = load_friction_terms(tmp_path / "spline.h5")
    assert isinstance(sp_par, TabulatedFriction) and sp_perp is None
    np.testing.assert_allclose(sp_par.gamma_values, spline.fit_parallel.term.gamma_values)

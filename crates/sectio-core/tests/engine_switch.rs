//! Switching engines never loses the simulation: an engine that refuses the state leaves
//! the old one running with everything as it was.

use sectio_core::contact::Candidates;
use sectio_core::cut::{BladeMove, CutAlgorithm, CutReport, SideLabels};
use sectio_core::engine::{Backend, CpuEngine, Engine, EngineError, thread_pool};
use sectio_core::obstacle::Obstacle;
use sectio_core::scene::Scene;
use sectio_core::step::ExternalForce;
use sectio_core::{Lattice, Params, State};

/// An engine whose device is always full.
struct Refuses;

impl Engine for Refuses {
    fn describe(&self) -> String {
        "refuses".into()
    }
    fn backend(&self) -> Backend {
        Backend::Gpu
    }
    fn step(
        &mut self,
        _: &Lattice,
        _: &Params,
        _: &mut State,
        _: &[ExternalForce],
        _: &[Obstacle<'_>],
        _: Option<&Candidates>,
    ) -> Result<(), EngineError> {
        Err(EngineError::Device("full".into()))
    }
    fn cut(
        &mut self,
        _: &Lattice,
        _: &mut State,
        _: BladeMove<'_>,
        _: &mut SideLabels,
        _: CutAlgorithm,
    ) -> Result<CutReport, EngineError> {
        Err(EngineError::Device("full".into()))
    }
    fn sync(&mut self, _: &mut State) -> Result<(), EngineError> {
        Ok(())
    }
    fn upload(&mut self, _: &State) -> Result<(), EngineError> {
        Err(EngineError::Device("out of memory".into()))
    }
    fn upload_flags(&mut self, _: &State) -> Result<(), EngineError> {
        Ok(())
    }
}

#[test]
fn a_refused_switch_keeps_the_old_engine_and_the_state() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/oblique-cut.toml");
    let mut sim = Scene::load(&path)
        .expect("scene")
        .simulation(Some(1))
        .expect("sim");
    for _ in 0..1500 {
        sim.step().expect("step");
    }
    let (before, steps, cut) = (
        sim.state.pos.clone(),
        sim.state.steps,
        sim.totals.springs_cut,
    );
    assert!(cut > 0, "the scene cuts from t = 1 s (step 800) on");
    let err = sim.set_engine(Box::new(Refuses)).expect_err("refused");
    assert!(err.to_string().contains("out of memory"));
    assert!(sim.engine_description().starts_with("cpu"));
    assert_eq!(sim.state.pos, before);
    assert_eq!((sim.state.steps, sim.totals.springs_cut), (steps, cut));
    sim.step().expect("the old engine still runs");
    // And a switch that works takes the state as it is.
    sim.set_engine(Box::new(CpuEngine::new(
        thread_pool(Some(2)).expect("threads"),
    )))
    .expect("switch");
    assert_eq!(sim.state.steps, steps + 1);
    sim.step().expect("runs on the new engine");
}

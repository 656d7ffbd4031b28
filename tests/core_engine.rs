//! The trial engine: every path a run can take (the fused single-link kernel, law (3)'s
//! per-step form on any plant, the general per-trial engine) gives the same numbers bit
//! for bit; a law and a plant of a user's own run in single runs and batches.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{LinearTimeVarying, MatrixSequence, SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams};
use ilc_core::{
    learn, learn_batch, learn_general, learn_until_stopped, rollout, single_link_reference, BatchOptions, BatchSetup, Disturbance, IlcError, Law,
    LawState, LearningGain, LearningResult, LearningSetup, Noise, PType, Plant, Region, RegionExit, RunOptions, Stopped,
};

/// A plant of a user's own: the single link behind a wrapper that is not built in, so
/// that runs take the per-step path and batches the per-realization one.
struct Mine(SingleLink);

impl Plant for Mine {
    fn state_dim(&self) -> usize {
        2
    }
    fn input_dim(&self) -> usize {
        1
    }
    fn output_dim(&self) -> usize {
        2
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.0.step(k, x, u, x_next)
    }
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        self.0.output(k, x, y)
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        self.0.input_matrix(k, x, out)
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        self.0.output_matrix(k, out)
    }
}

fn link() -> SingleLink {
    SingleLink::new(SingleLinkParams::REPRODUCTION).expect("valid parameters")
}

fn link_setup(gain: LearningGain, disturbance: Disturbance) -> LearningSetup {
    let (reference, x0) = single_link_reference(&link(), 60, std::f64::consts::FRAC_PI_2).expect("reference");
    LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: (0..60).map(|k| 0.01 * k as f64).collect(),
        law: Arc::new(PType::new(gain)),
        disturbance,
        region: None,
    }
}

/// The disturbances a run can have: none, drawn, given (per trial or the same each trial).
fn disturbances(p: usize, m: usize, n: usize, trials: usize) -> Vec<Disturbance> {
    vec![
        Disturbance::default(),
        Disturbance::uniform(1e-3, 1e-4, 1e-3, 7),
        Disturbance {
            w: Noise::Given { values: (0..trials * n * p).map(|i| 1e-4 * ((i as f64) * 0.37).sin()).collect(), per_trial: true },
            v: Noise::Given { values: (0..(n + 1) * m).map(|i| 1e-5 * ((i as f64) * 0.11).cos()).collect(), per_trial: false },
            x0: Noise::Zero,
            seed: 0,
            first_trial: 0,
        },
    ]
}

/// `learn` (whatever path it takes) against the general engine, bit for bit, for every
/// disturbance, with and without the history, alpha = 1 and not.
fn assert_paths_agree<P: Plant>(what: &str, plant: &P, setup: &LearningSetup, trials: usize) {
    let (p, m, n) = (plant.state_dim(), plant.output_dim(), setup.u0.len() / plant.input_dim());
    let cancel = AtomicBool::new(false);
    for disturbance in disturbances(p, m, n, trials) {
        for (keep_history, alpha) in [(false, 1.0), (true, 1.0), (true, 1.2)] {
            let run = LearningSetup { disturbance: disturbance.clone(), ..setup.clone() };
            let options = RunOptions { trials, keep_history, alpha };
            let fast = learn_until_stopped(plant, &run, &options, &cancel);
            let general = learn_general(plant, &run, &options, &cancel);
            assert_eq!(fast, general, "{what}: history {keep_history}, alpha {alpha}, {:?}", disturbance.w);
        }
    }
}

#[test]
fn every_path_gives_the_general_engines_numbers() {
    let constant = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let varying = LearningGain::TimeVarying((0..60).map(|k| DMatrix::from_row_slice(1, 2, &[1.5 + 0.01 * k as f64, 2.0])).collect());
    for gain in [constant, varying] {
        let setup = link_setup(gain, Disturbance::default());
        // the fused kernel and the per-step form on a plant of one's own (expression
        // plants: ilc-expr's tests)
        assert_paths_agree("single link (fused)", &link(), &setup, 7);
        assert_paths_agree("own plant (per-step form)", &Mine(link()), &setup, 7);
    }
    // A two-link arm (p = 4, r = 2, m = 4: the run-time-shape copy) and a linear plant
    // (p = 3, r = 1, m = 1: a small-shape copy).
    let arm = TwoLinkArm::new(TwoLinkArmParams { dt: 0.02, ..TwoLinkArmParams::DEFAULT }).expect("arm");
    let n = 20;
    let arm_setup = LearningSetup {
        reference: (0..(n + 1) * 4).map(|i| 0.01 * (i as f64 * 0.3).sin()).collect(),
        x0: vec![0.0; 4],
        u0: vec![0.0; n * 2],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(2, 4, &[0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.05])))),
        disturbance: Disturbance::default(),
        region: None,
    };
    assert_paths_agree("two-link arm", &arm, &arm_setup, 5);
    let lti = LinearTimeVarying::new(
        MatrixSequence::Constant(DMatrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, 0.0, 1.0, 0.1, -0.2, -0.3, 0.9])),
        MatrixSequence::Constant(DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 0.1])),
        MatrixSequence::Constant(DMatrix::from_row_slice(1, 3, &[1.0, 1.0, 0.0])),
    )
    .expect("plant");
    let lti_setup = LearningSetup {
        reference: (0..=30).map(|k| (k as f64 * 0.2).sin()).collect(),
        x0: vec![0.0; 3],
        u0: vec![0.0; 30],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 1, &[5.0])))),
        disturbance: Disturbance::default(),
        region: None,
    };
    assert_paths_agree("linear plant", &lti, &lti_setup, 9);
}

#[test]
fn every_path_stops_where_the_general_engine_stops() {
    // rho = |1 - 400 dt/(n J)| > 1: the error explodes within a few trials
    let setup = link_setup(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[400.0, 400.0])), Disturbance::default());
    let options = RunOptions { trials: 200, keep_history: true, alpha: 1.0 };
    let cancel = AtomicBool::new(false);
    let general = learn_general(&link(), &setup, &options, &cancel);
    let Err(Stopped { error: IlcError::Divergence { trial, .. }, completed: Some(done) }) = &general else {
        panic!("expected a divergence, got {general:?}")
    };
    assert_eq!(done.trials, *trial);
    assert_eq!(learn_until_stopped(&link(), &setup, &options, &cancel), general);
    assert_eq!(learn_until_stopped(&Mine(link()), &setup, &options, &cancel), general);
    // cancelled before the first trial: no trial, u_0 as the next input
    let stopped = learn_general(&link(), &setup, &options, &AtomicBool::new(true)).expect_err("cancelled");
    assert_eq!(stopped.error, IlcError::Interrupted { completed: 0 });
    assert_eq!(stopped.completed.expect("completed").next_input, setup.u0);
}

/// A law of a user's own: u_{i+1}(k) = u_i(k) + gamma e_i(k+1) of the rate output only,
/// with a time-varying gamma that it changes itself after every trial (state kept
/// between trials).
#[derive(Debug)]
struct Decaying {
    gamma: f64,
}

struct DecayingRun {
    gamma: f64,
}

impl Law for Decaying {
    fn kind(&self) -> &'static str {
        "decaying"
    }
    fn check(&self, problem: &ilc_core::laws::Problem<'_>) -> Result<(), IlcError> {
        match problem.dims {
            (_, 1, 2) => Ok(()),
            dims => Err(IlcError::DimensionMismatch { what: "plant", expected: "r = 1, m = 2".into(), got: format!("{dims:?}") }),
        }
    }
    fn start(&self, _problem: &ilc_core::laws::Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        Ok(Box::new(DecayingRun { gamma: self.gamma }))
    }
}

impl LawState for DecayingRun {
    fn next_input(
        &mut self,
        _problem: &ilc_core::laws::Problem<'_>,
        trial: &ilc_core::laws::Trial<'_>,
        next: &mut [f64],
    ) -> Result<ilc_core::laws::Next, IlcError> {
        for (k, u) in next.iter_mut().enumerate() {
            *u += self.gamma * trial.error[2 * (k + 1) + 1];
        }
        self.gamma *= 0.9;
        Ok(ilc_core::laws::Next::Trial)
    }
}

#[test]
fn a_law_of_ones_own_runs_and_keeps_its_state() {
    let mut setup = link_setup(LearningGain::Constant(DMatrix::zeros(1, 2)), Disturbance::default());
    setup.law = Arc::new(Decaying { gamma: 2.0 });
    let result = learn(&link(), &setup, &RunOptions { trials: 6, keep_history: true, alpha: 1.0 }).expect("run");
    // by hand: rollout, then the law
    let (mut u, mut gamma) = (setup.u0.clone(), 2.0);
    let (mut x, mut y) = (vec![0.0; 61 * 2], vec![0.0; 61 * 2]);
    for i in 0..6 {
        rollout(&link(), &setup.x0, &u, None, None, &mut x, &mut y).expect("rollout");
        let e: Vec<f64> = setup.reference.iter().zip(&y).map(|(r, y)| r - y).collect();
        let history = result.history.as_ref().expect("history");
        assert_eq!(&history.e[i * 122..(i + 1) * 122], &e[..], "trial {i}");
        for (k, uk) in u.iter_mut().enumerate() {
            *uk += gamma * e[2 * (k + 1) + 1];
        }
        gamma *= 0.9;
    }
    assert_eq!(result.next_input, u);
    // its check runs before any trial
    let mut arm_setup = setup.clone();
    arm_setup.u0 = vec![0.0; 2 * 60];
    arm_setup.reference = vec![0.0; 61 * 4];
    arm_setup.x0 = vec![0.0; 4];
    let arm = TwoLinkArm::new(TwoLinkArmParams::DEFAULT).expect("arm");
    let err = learn(&arm, &arm_setup, &RunOptions { trials: 2, keep_history: false, alpha: 1.0 }).expect_err("wrong dims");
    assert!(matches!(err, IlcError::DimensionMismatch { what: "plant", .. }), "{err:?}");
}

#[test]
fn a_batch_of_plants_of_ones_own_equals_their_single_runs() {
    let plants: Vec<Mine> = (0..5)
        .map(|b| Mine(SingleLink::new(SingleLinkParams { jm: 0.012 * (1.0 + 0.05 * b as f64), ..SingleLinkParams::REPRODUCTION }).expect("link")))
        .collect();
    let run = link_setup(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])), Disturbance::uniform(1e-3, 1e-4, 1e-3, 4));
    let setup = BatchSetup {
        realizations: 5,
        first_realization: 0,
        reference: run.reference.clone(),
        x0: run.x0.clone(),
        u0: run.u0.clone(),
        law: run.law.clone(),
        disturbance: run.disturbance.clone(),
    };
    let batch = learn_batch(&plants, &setup, &BatchOptions { trials: 8, per_realization: true }, &AtomicBool::new(false)).expect("batch");
    assert!(!batch.vectorized);
    let per = batch.max_abs_error.expect("per realization");
    for (b, plant) in plants.iter().enumerate() {
        let mut single = run.clone();
        single.disturbance.seed = ilc_core::SplitMix64::realization_seed(4, b as u64);
        let one = learn(plant, &single, &RunOptions { trials: 8, keep_history: false, alpha: 1.0 }).expect("single");
        assert_eq!(&per[b * 16..(b + 1) * 16], &one.max_abs_error[..], "realization {b}");
        assert_eq!(&batch.next_input[b * 60..(b + 1) * 60], &one.next_input[..], "realization {b}");
    }
    // a law of one's own in a batch
    let own = BatchSetup { law: Arc::new(Decaying { gamma: 2.0 }), ..setup };
    let batch = learn_batch(&plants, &own, &BatchOptions { trials: 4, per_realization: true }, &AtomicBool::new(false)).expect("batch");
    let mut single = run.clone();
    single.law = Arc::new(Decaying { gamma: 2.0 });
    let one = learn(&plants[0], &single, &RunOptions { trials: 4, keep_history: false, alpha: 1.0 }).expect("single");
    assert_eq!(&batch.next_input[..60], &one.next_input[..]);
}

#[test]
fn known_inputs_add_the_learned_input_to_the_known_one() {
    use ilc_core::plants::KnownInputs;
    // a linear plant with two inputs; the second is learned, the first known
    let inner = LinearTimeVarying::new(
        MatrixSequence::Constant(DMatrix::from_row_slice(2, 2, &[0.9, 0.1, 0.0, 0.8])),
        MatrixSequence::Constant(DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.1])),
        MatrixSequence::Constant(DMatrix::from_row_slice(1, 2, &[1.0, 1.0])),
    )
    .expect("plant");
    let n = 12;
    let known: Vec<f64> = (0..n).flat_map(|k| [0.1 * k as f64, 0.5]).collect();
    let plant = KnownInputs::new(Arc::new(inner.clone()), known.clone(), vec![1]).expect("known inputs");
    assert_eq!((plant.state_dim(), plant.input_dim(), plant.output_dim(), plant.max_horizon()), (2, 1, 1, Some(n)));
    let u: Vec<f64> = (0..n).map(|k| (k as f64).sin()).collect();
    let full: Vec<f64> = (0..n).flat_map(|k| [known[2 * k], known[2 * k + 1] + u[k]]).collect();
    let (mut x, mut y, mut xf, mut yf) = (vec![0.0; 2 * (n + 1)], vec![0.0; n + 1], vec![0.0; 2 * (n + 1)], vec![0.0; n + 1]);
    rollout(&plant, &[0.0, 0.0], &u, None, None, &mut x, &mut y).expect("rollout");
    rollout(&inner, &[0.0, 0.0], &full, None, None, &mut xf, &mut yf).expect("rollout");
    assert_eq!((x, y), (xf, yf));
    let mut b = DMatrix::zeros(2, 1);
    plant.input_matrix(0, &[0.0, 0.0], &mut b);
    assert_eq!(b.as_slice(), &[0.0, 0.1]);
    assert!(plant.is_linear());
    // a longer horizon than the known inputs is refused; so are bad channels
    assert!(rollout(&plant, &[0.0, 0.0], &vec![0.0; n + 1], None, None, &mut vec![0.0; 2 * (n + 2)], &mut vec![0.0; n + 2]).is_err());
    for learned in [vec![2], vec![1, 1], vec![]] {
        assert!(KnownInputs::new(Arc::new(inner.clone()), known.clone(), learned).is_err());
    }
    assert!(KnownInputs::new(Arc::new(inner.clone()), vec![0.0; 3], vec![0]).is_err());
}

/// The first (trial, step, state) of a history's x (T x (n+1) x p) outside lower..upper.
fn first_exit(x: &[f64], p: usize, n: usize, region: &Region) -> Option<RegionExit> {
    x.chunks_exact(p).enumerate().find_map(|(at, xk)| {
        let j = (0..p).find(|&j| xk[j] < region.lower[j] || xk[j] > region.upper[j])?;
        Some(RegionExit { trial: at / (n + 1), step: at % (n + 1), state: j, value: xk[j], lower: region.lower[j], upper: region.upper[j] })
    })
}

#[test]
fn a_region_records_where_the_state_first_leaves_it_and_changes_no_number() {
    let arm = TwoLinkArm::new(TwoLinkArmParams { dt: 0.02, ..TwoLinkArmParams::DEFAULT }).expect("arm");
    let n = 20;
    let plain = LearningSetup {
        reference: (0..=n)
            .flat_map(|k| {
                let a = 0.5 * k as f64 / n as f64;
                [a, -a, 0.0, 0.0]
            })
            .collect(),
        x0: vec![0.0; 4],
        u0: vec![0.0; n * 2],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(2, 4, &[0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.05])))),
        disturbance: Disturbance::default(),
        region: None,
    };
    let cancel = AtomicBool::new(false);
    let options = RunOptions { trials: 6, keep_history: true, alpha: 1.0 };
    let reference = learn_until_stopped(&arm, &plain, &options, &cancel).expect("run");
    let h = reference.history.as_ref().expect("history");
    // A box the run leaves somewhere: half the largest |x_j| it reaches.
    let reach: Vec<f64> = (0..4).map(|j| h.x.chunks_exact(4).map(|x| x[j].abs()).fold(0.0, f64::max)).collect();
    let lower: Vec<f64> = reach.iter().map(|r| -0.5 * r).collect();
    let upper: Vec<f64> = reach.iter().map(|r| 0.5 * r).collect();
    let region = Region { lower, upper };
    let expected = first_exit(&h.x, 4, n, &region).expect("the run leaves the box");
    let watched = LearningSetup { region: Some(region.clone()), ..plain.clone() };
    for keep_history in [true, false] {
        let options = RunOptions { keep_history, ..options };
        let got = learn_until_stopped(&arm, &watched, &options, &cancel).expect("run");
        assert_eq!(got.left_region, Some(expected), "history {keep_history}");
        assert_eq!(learn_general(&arm, &watched, &options, &cancel).expect("run"), got, "the general engine agrees");
        // The numbers are those of the run without a region, bit for bit.
        let without = learn_until_stopped(&arm, &plain, &options, &cancel).expect("run");
        assert_eq!(LearningResult { left_region: None, ..got }, without);
    }
    // A box around everything: no record.
    let wide = Region { lower: vec![-1e3; 4], upper: vec![1e3; 4] };
    let inside = learn_until_stopped(&arm, &LearningSetup { region: Some(wide), ..plain.clone() }, &options, &cancel).expect("run");
    assert_eq!(inside, reference);
    // The single link with a region takes the per-step path: the fused kernel's numbers.
    let setup = link_setup(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])), Disturbance::uniform(1e-3, 1e-4, 1e-3, 7));
    let fused = learn_until_stopped(&link(), &setup, &options, &cancel).expect("run");
    let tight = Region { lower: vec![-1.0, -1.0], upper: vec![1.0, 1.0] };
    let got = learn_until_stopped(&link(), &LearningSetup { region: Some(tight.clone()), ..setup.clone() }, &options, &cancel).expect("run");
    assert_eq!(got.left_region, first_exit(&got.history.as_ref().expect("history").x, 2, 60, &tight));
    assert!(got.left_region.is_some());
    assert_eq!(LearningResult { left_region: None, ..got }, fused);
    // A bad region is refused before any trial.
    for (bad, what) in [
        (Region { lower: vec![0.0; 3], upper: vec![1.0; 4] }, "region lower corner"),
        (Region { lower: vec![0.0, 0.0, 2.0, 0.0], upper: vec![1.0; 4] }, "region"),
        (Region { lower: vec![f64::NAN; 4], upper: vec![1.0; 4] }, "region lower corner"),
    ] {
        let err = learn(&arm, &LearningSetup { region: Some(bad), ..plain.clone() }, &options).expect_err("refused");
        assert!(format!("{err}").starts_with(what), "{err}");
    }
}

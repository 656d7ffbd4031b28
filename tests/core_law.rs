//! Law (3), u_{i+1}(k) = u_i(k) + L(k) e_i(k+1), against hand computations with small
//! integers (every product and sum is exact in f64, so equality is exact).

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::PType;
use ilc_core::{learn, single_link_reference, update, Disturbance, LearningGain, LearningSetup, RunOptions};
use std::sync::Arc;

#[test]
fn constant_gain_update_equals_hand_computation() {
    // r = 2, m = 3, n = 3.
    let l = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 0.0, -1.0, 3.0, 1.0]);
    let mut u = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let e = vec![
        100.0, -200.0, 300.0, // e(0): never used
        1.0, 0.0, -1.0, // e(1)
        2.0, 1.0, 0.0, // e(2)
        -3.0, 2.0, 5.0, // e(3)
    ];
    update(&LearningGain::Constant(l), &mut u, &e).unwrap();
    // u(0) += L e(1) = (1*1 + 2*0 + 0*-1, -1*1 + 3*0 + 1*-1) = (1, -2)
    // u(1) += L e(2) = (2 + 2, -2 + 3 + 0) = (4, 1)
    // u(2) += L e(3) = (-3 + 4, 3 + 6 + 5) = (1, 14)
    assert_eq!(u, vec![2.0, 0.0, 7.0, 5.0, 6.0, 20.0]);
}

#[test]
fn time_varying_gain_update_equals_hand_computation() {
    // r = 1, m = 2, n = 4, L(k) = [k+1, -k].
    let gains: Vec<DMatrix<f64>> = (0..4).map(|k| DMatrix::from_row_slice(1, 2, &[k as f64 + 1.0, -(k as f64)])).collect();
    let mut u = vec![10.0, 20.0, 30.0, 40.0];
    let e = vec![9.0, 9.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
    update(&LearningGain::TimeVarying(gains), &mut u, &e).unwrap();
    // u(0) += 1*1 - 0*2 = 1; u(1) += 2*3 - 1*4 = 2; u(2) += 3*5 - 2*6 = 3;
    // u(3) += 4*7 - 3*8 = 4.
    assert_eq!(u, vec![11.0, 22.0, 33.0, 44.0]);

    // A time-varying gain whose matrices are all equal gives the constant-gain result.
    let l = DMatrix::from_row_slice(1, 2, &[2.0, -3.0]);
    let mut a = vec![1.0, 2.0, 3.0, 4.0];
    let mut b = a.clone();
    update(&LearningGain::Constant(l.clone()), &mut a, &e).unwrap();
    update(&LearningGain::TimeVarying(vec![l; 4]), &mut b, &e).unwrap();
    assert_eq!(a, b);
    assert_eq!(a, vec![1.0 + 2.0 - 6.0, 2.0 + 6.0 - 12.0, 3.0 + 10.0 - 18.0, 4.0 + 14.0 - 24.0]);
}

#[test]
fn law_uses_e_of_k_plus_1_and_never_e_of_0() {
    let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let u0 = vec![0.5, -1.5, 4.0];
    let mut e = vec![0.0; 8];
    // Changing only e(0) changes nothing.
    let mut base = u0.clone();
    update(&gain, &mut base, &e).unwrap();
    assert_eq!(base, u0, "zero error beyond k = 0 leaves u unchanged");
    e[0] = 1e6;
    e[1] = -7.0;
    let mut with_e0 = u0.clone();
    update(&gain, &mut with_e0, &e).unwrap();
    assert_eq!(with_e0, u0, "e(0) must not enter law (3)");

    // A unit error at time j moves only u(j - 1).
    for j in 1..=3 {
        let mut e = vec![0.0; 8];
        e[2 * j] = 1.0;
        e[2 * j + 1] = 3.0;
        let mut u = u0.clone();
        update(&gain, &mut u, &e).unwrap();
        for k in 0..3 {
            let want = if k + 1 == j { u0[k] + 2.0 * 1.0 + 2.0 * 3.0 } else { u0[k] };
            assert_eq!(u[k], want, "e({j}) moved u({k})");
        }
    }
}

#[test]
fn learn_applies_exactly_the_public_law() {
    // learn's u_{i+1} is bit for bit update(u_i, e_i).
    let plant = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let (reference, x0) = single_link_reference(&plant, 30, 1.0).unwrap();
    let gain = LearningGain::TimeVarying((0..30).map(|k| DMatrix::from_row_slice(1, 2, &[1.0 + 0.01 * k as f64, 2.0])).collect());
    let setup = LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.1; 30],
        law: Arc::new(PType::new(gain.clone())),
        disturbance: Disturbance::uniform(1e-3, 1e-4, 1e-3, 3),
        region: None,
    };
    let res = learn(&plant, &setup, &RunOptions { trials: 6, keep_history: true, alpha: 1.0 }).unwrap();
    let h = res.history.as_ref().unwrap();
    let (n, m) = (30, 2);
    for i in 0..6 {
        let mut u = h.u[i * n..(i + 1) * n].to_vec();
        update(&gain, &mut u, &h.e[i * (n + 1) * m..(i + 1) * (n + 1) * m]).unwrap();
        let next = if i + 1 < 6 { &h.u[(i + 1) * n..(i + 2) * n] } else { &res.next_input[..] };
        assert_eq!(u, next, "trial {i}");
    }
    // e = y_d - y, exactly.
    for i in 0..6 {
        for j in 0..(n + 1) * m {
            let k = i * (n + 1) * m + j;
            assert_eq!(h.e[k], setup.reference[j] - h.y[k]);
        }
    }
}

#[test]
fn a_saturated_plant_gets_the_projected_law_and_counts_the_samples_at_a_limit() {
    // learn on a Saturated plant: u_{i+1} = clip(update(u_i, e_i)) bit for bit, the
    // plant's rollout at the clipped input, and saturated[i] = samples of u_i at a limit.
    use ilc_core::plants::Saturated;
    use ilc_core::Plant;
    let link = Arc::new(SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap());
    let (reference, x0) = single_link_reference(&link, 30, 1.0).unwrap();
    let sat = Saturated::new(link.clone(), vec![-1.2], vec![1.2]).unwrap();
    let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let setup = LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![3.0; 30], // beyond the limit: clipped before trial 0
        law: Arc::new(PType::new(gain.clone())),
        disturbance: Disturbance::uniform(0.0, 0.0, 0.0, 0),
        region: None,
    };
    let options = RunOptions { trials: 6, keep_history: true, alpha: 1.0 };
    let res = learn(&sat, &setup, &options).unwrap();
    let h = res.history.as_ref().unwrap();
    let (n, m) = (30, 2);
    let clip = |u: &mut Vec<f64>| u.iter_mut().for_each(|v| *v = v.clamp(-1.2, 1.2));
    let mut u = vec![1.2; 30];
    for i in 0..6 {
        assert_eq!(&h.u[i * n..(i + 1) * n], &u[..], "trial {i}");
        let at_limit = u.iter().filter(|v| (v.abs() - 1.2).abs() <= 1e-9 * 2.2).count();
        assert_eq!(res.saturated[i], at_limit, "trial {i}");
        // The trial is the unsaturated link's rollout of the (already clipped) input.
        let (mut x, mut y) = (vec![0.0; (n + 1) * 2], vec![0.0; (n + 1) * m]);
        ilc_core::rollout(&*link, &setup.x0, &u, None, None, &mut x, &mut y).unwrap();
        assert_eq!(&h.y[i * (n + 1) * m..(i + 1) * (n + 1) * m], &y[..], "trial {i}");
        update(&gain, &mut u, &h.e[i * (n + 1) * m..(i + 1) * (n + 1) * m]).unwrap();
        clip(&mut u);
    }
    assert_eq!(res.next_input, u);
    assert!(res.saturated[0] == 30 && res.saturated[1..].iter().all(|&c| c > 0));
    assert!(sat.input_limits().is_some() && link.input_limits().is_none());
}

//! The expression compiler on arbitrary bytes: the input is split at NUL bytes into the
//! strings of a 2-state, 1-input plant (f[0], f[1], B[0][0], B[1][0], A[0][0], A[0][1]).
//! Any outcome but a panic is fine: a plant, or an `IlcError`; a plant must then step,
//! give outputs and Jacobians without panicking, whatever the numbers.
#![no_main]

use ilc_expr::{ExpressionPlant, ExpressionPlantSpec};
use ilc_core::nalgebra::DMatrix;
use ilc_core::Plant;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let mut parts = text.split('\0').map(str::to_owned);
    let mut next = || parts.next().unwrap_or_else(|| "x".to_owned());
    let spec = ExpressionPlantSpec::new(0.1)
        .states(["x", "v"])
        .inputs(["u"])
        .parameter("c", 0.5)
        .f([next(), next()])
        .b([[next()], [next()]])
        .a([[next(), next()]]);
    if let Ok(plant) = ExpressionPlant::new(&spec) {
        let mut x_next = [0.0; 2];
        let mut y = [0.0; 1];
        for (k, x) in [[0.1, -0.2], [f64::MAX, 0.0], [0.0, f64::NAN]].iter().enumerate() {
            plant.step(k, x, &[1.0], &mut x_next);
            plant.output(k, x, &mut y);
            let mut jac = DMatrix::zeros(2, 2);
            plant.state_jacobian(k, x, &[1.0], &mut jac);
        }
    }
});

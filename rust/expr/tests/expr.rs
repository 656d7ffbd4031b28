//! Expression plants: grammar and precedence, functions against std, error messages,
//! robustness on random input, exact derivatives, lanes against the scalar step, and the
//! paper's single link given as strings against the built-in `SingleLink`.

use std::f64::consts::PI;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::PType;
use ilc_core::{learn, single_link_reference, Disturbance, IlcError, LearningGain, LearningResult, LearningSetup, Plant, RunOptions, LANES};
use ilc_expr::{ExpressionPlant, ExpressionPlantSpec};
use std::sync::Arc;

// ---------------------------------------------------------------------------------------
// Helpers

/// A deterministic generator (xorshift64*), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
    fn pick<'a>(&mut self, items: &[&'a str]) -> &'a str {
        items[self.below(items.len())]
    }
}

/// One state `x`, one input, parameter `p = 0.75`, dt = 0.1, f = [src].
fn scalar_spec(src: &str) -> ExpressionPlantSpec {
    ExpressionPlantSpec::new(0.1).states(["x"]).inputs(["u"]).parameter("p", 0.75).f([src]).b([["0"]]).a([["1"]])
}

/// f(x) at step k (B = 0, so x_next = f).
fn eval_at(src: &str, x: f64, k: usize) -> f64 {
    let plant = ExpressionPlant::new(&scalar_spec(src)).unwrap_or_else(|e| panic!("{src:?}: {e}"));
    let mut next = [0.0];
    plant.step(k, &[x], &[0.0], &mut next);
    next[0]
}

fn eval(src: &str) -> f64 {
    eval_at(src, 3.0, 0)
}

fn same_bits(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn message(result: Result<ExpressionPlant, IlcError>) -> String {
    match result {
        Err(IlcError::InvalidParameter { message, .. }) => message,
        Err(other) => panic!("expected InvalidParameter, got {other:?}"),
        Ok(_) => panic!("expected an error"),
    }
}

fn f_error(src: &str) -> String {
    let spec = ExpressionPlantSpec::new(0.1).states(["x1", "x2"]).inputs(["u"]).parameter("w", 2.0).f(["x2", src]).b([["0"], ["1"]]).a([["1", "0"]]);
    let result = ExpressionPlant::new(&spec);
    if let Err(IlcError::InvalidParameter { what, .. }) = &result {
        assert_eq!(*what, "expression", "{src:?}");
    }
    message(result)
}

/// The same model written with the raw physical constants.
fn single_link_raw(p: &SingleLinkParams) -> ExpressionPlantSpec {
    ExpressionPlantSpec::new(p.dt)
        .states(["theta_m", "omega_m"])
        .inputs(["tau"])
        .parameter("n", p.n)
        .parameter("Jm", p.jm)
        .parameter("Jl", p.jl)
        .parameter("Bm", p.bm)
        .parameter("Bl", p.bl)
        .parameter("M", p.mass)
        .parameter("g", p.gravity)
        .parameter("l", p.length)
        .f(["theta_m + dt*omega_m", "omega_m + dt/(Jm + Jl/n**2) * (-(Bm + Bl/n**2)*omega_m - M*g*l/n*sin(theta_m/n))"])
        .b([["0"], ["dt/(Jm + Jl/n**2)"]])
        .a([["1/n", "0"], ["0", "1/n"]])
}

/// A 3-state, 2-input plant using every function, with a state-dependent B and a
/// time-varying A.
fn rich_spec() -> ExpressionPlantSpec {
    ExpressionPlantSpec::new(0.05)
        .states(["a", "b", "c"])
        .inputs(["u1", "u2"])
        .parameter("w", 1.3)
        .parameter("q", -0.4)
        .f([
            "a + dt*(b*cos(c) - q*tan(0.3*a)) + 0.01*exp(-a**2)*log(2 + b**2)",
            "b + dt*(sqrt(1 + c**2) - abs(a - 0.2)*w) + 0.02*tanh(b*c) + 0.01*atan2(a, 1 + b**2)",
            "c + dt*(min(a, b) - max(c, 0.5*w)) + 0.001*pow(1.5 + sin(a), 2.5) - 0.01*c**3/(1 + a**2)",
        ])
        .b([["dt*(1 + 0.1*sin(a))", "0"], ["0", "dt*exp(-0.5*c**2)"], ["0.01*cos(t)", "dt*q*b"]])
        .a([["1", "0", "0"], ["0", "cos(0.1*k)", "sin(t)"]])
}

// ---------------------------------------------------------------------------------------
// Grammar

#[test]
fn precedence_follows_python() {
    let pins: &[(&str, f64)] = &[
        ("-2**2", -4.0),
        ("2**3**2", 512.0),
        ("2**-1", 0.5),
        ("(-2)**2", 4.0),
        ("-x**2", -9.0),
        ("(-x)**2", 9.0),
        ("2**-1**2", 0.5),
        ("-2**-2", -0.25),
        ("2**2**-1", std::f64::consts::SQRT_2),
        ("2**-2**-1", 2f64.powf(-0.5)),
        ("2*3+4", 10.0),
        ("2+3*4", 14.0),
        ("10-4-3", 3.0),
        ("16/4/2", 2.0),
        ("1/2*4", 2.0),
        ("2**3*2", 16.0),
        ("2*3**2", 18.0),
        ("-3**2*2", -18.0),
        ("--2", 2.0),
        ("+-+2", -2.0),
        ("2*-3", -6.0),
        ("-2*-3", 6.0),
        ("3 - -3", 6.0),
        ("(1+2)*3", 9.0),
        ("1e-3*1000", 1.0),
        (".5 + 1.", 1.5),
        ("2.5E2", 250.0),
        ("x*x - 2*x", 3.0),
        ("-x - -x", 0.0),
        ("((((x))))", 3.0),
        ("  x\t+\n1 ", 4.0),
        ("pow(2, 3) ** 2", 64.0),
        ("-pow(2, 2)", -4.0),
        ("min(4, x) * max(1, 2)", 6.0),
        ("p*4", 3.0),
    ];
    for &(src, want) in pins {
        let got = eval(src);
        assert!(same_bits(got, want), "{src}: got {got}, want {want}");
    }
}

#[test]
fn precedence_is_the_same_on_states_and_literals() {
    // The same expressions with x = 2 in place of the literal: folding and runtime agree.
    for (lit, var) in [("-2**2", "-x**2"), ("2**3**2", "x**3**x"), ("2**-1", "x**-1"), ("-2**-2", "-x**-x")] {
        assert!(same_bits(eval(lit), eval_at(var, 2.0, 0)), "{lit} vs {var}");
    }
}

#[test]
fn builtin_names_k_t_dt_pi_e() {
    assert_eq!(eval_at("k", 0.0, 7), 7.0);
    assert!(same_bits(eval_at("t", 0.0, 3), 3.0 * 0.1));
    assert_eq!(eval("dt"), 0.1);
    assert_eq!(eval("pi"), PI);
    assert_eq!(eval("e"), std::f64::consts::E);
    // No user name may take them (a parameter dt used to shadow the expressions' dt
    // while the plant kept its own time step).
    let spec = ExpressionPlantSpec::new(0.1).states(["x"]).inputs(["u"]).parameter("dt", 2.0).f(["dt*x"]).b([["0"]]).a([["1"]]);
    assert!(matches!(ExpressionPlant::new(&spec), Err(IlcError::InvalidParameter { what: "parameters", .. })));
}

#[test]
fn every_function_matches_its_definition_bit_for_bit() {
    type F1 = fn(f64) -> f64;
    // sin and cos are the built-in plants' (ilc_core::trig), the others std's.
    let unary: &[(&str, F1)] = &[
        ("sin", ilc_core::trig::sin),
        ("cos", ilc_core::trig::cos),
        ("tan", f64::tan),
        ("exp", f64::exp),
        ("log", f64::ln),
        ("sqrt", f64::sqrt),
        ("abs", f64::abs),
        ("tanh", f64::tanh),
    ];
    let xs = [-3.7, -1.0, -0.0, 0.0, 1e-300, 0.3, 1.0, 2.5, 100.0, 1e10];
    for &(name, f) in unary {
        let plant = ExpressionPlant::new(&scalar_spec(&format!("{name}(x)"))).unwrap();
        for &x in &xs {
            let mut next = [0.0];
            plant.step(0, &[x], &[0.0], &mut next);
            assert!(same_bits(next[0], f(x)), "{name}({x}): {} vs {}", next[0], f(x));
            // Folded at compile time: the same bits.
            let lit = eval(&format!("{name}({x:e})"));
            assert!(same_bits(lit, f(x)), "{name}({x:e}) folded: {lit} vs {}", f(x));
        }
    }
    type F2 = fn(f64, f64) -> f64;
    let python_min: F2 = |a, b| if b < a { b } else { a };
    let python_max: F2 = |a, b| if b > a { b } else { a };
    let binary: &[(&str, F2)] = &[("atan2", f64::atan2), ("pow", f64::powf), ("min", python_min), ("max", python_max)];
    let spec = |src: &str| ExpressionPlantSpec::new(0.1).states(["x", "y"]).inputs(["u"]).f([src, "y"]).b([["0"], ["0"]]).a([["1", "0"]]);
    let ys = [-2.0, -0.5, 0.0, 0.5, 3.0, 7.25];
    for &(name, f) in binary {
        let plant = ExpressionPlant::new(&spec(&format!("{name}(x, y)"))).unwrap();
        for &x in &xs {
            for &y in &ys {
                let mut next = [0.0; 2];
                plant.step(0, &[x, y], &[0.0], &mut next);
                assert!(same_bits(next[0], f(x, y)), "{name}({x}, {y}): {} vs {}", next[0], f(x, y));
            }
        }
    }
    // ** is pow, except x**2 which is x*x (documented).
    let plant = ExpressionPlant::new(&spec("x**y")).unwrap();
    let mut next = [0.0; 2];
    plant.step(0, &[1.7, 0.3], &[0.0], &mut next);
    assert!(same_bits(next[0], 1.7f64.powf(0.3)));
    assert!(same_bits(eval_at("x**2", 1.1, 0), 1.1 * 1.1));
    // Python's min/max with NaN: min(nan, 1) is nan, min(1, nan) is 1.
    assert!(eval_at("min(x, 1)", f64::NAN, 0).is_nan());
    assert_eq!(eval_at("min(1, x)", f64::NAN, 0), 1.0);
    assert_eq!(eval_at("max(1, x)", f64::NAN, 0), 1.0);
    // Out-of-domain arguments are NaN, not errors.
    assert!(eval("log(-1)").is_nan());
    assert!(eval_at("sqrt(x)", -1.0, 0).is_nan());
}

// ---------------------------------------------------------------------------------------
// Errors

#[test]
fn malformed_expressions_report_name_and_position() {
    let cases: &[(&str, &str)] = &[
        ("x1 + omegax", "f[1]: unknown name 'omegax' at position 5"),
        ("", "f[1]: empty expression at position 0"),
        ("   ", "f[1]: empty expression at position 0"),
        ("x1 +", "f[1]: unexpected end of expression at position 4"),
        ("(x1 + 1", "f[1]: unclosed '(' at position 0"),
        ("x1 + 1)", "f[1]: unmatched ')' at position 6"),
        ("()", "f[1]: unexpected ')' at position 1"),
        ("x1 * * x2", "f[1]: unexpected '*' at position 5"),
        ("sin(x1, 2)", "f[1]: sin() takes 1 argument, got 2 at position 0"),
        ("1 + atan2(x1)", "f[1]: atan2() takes 2 arguments, got 1 at position 4"),
        ("min()", "f[1]: min() takes 2 arguments, got 0 at position 0"),
        ("foo(x1)", "f[1]: unknown function 'foo' at position 0"),
        ("x1 x2", "f[1]: unexpected name 'x2' after a complete expression at position 3"),
        ("2x1", "f[1]: unexpected name 'x1' after a complete expression at position 1"),
        ("1.2.3", "f[1]: unexpected number 0.3 after a complete expression at position 3"),
        ("2^3", "f[1]: unexpected character '^' (use ** for powers) at position 1"),
        ("7 % 2", "f[1]: unsupported operator '%' at position 2"),
        ("1 // 2", "f[1]: unsupported operator '//' (floor division) at position 2"),
        ("1e+", "f[1]: malformed number '1e+' (exponent without digits) at position 0"),
        ("x1 + 1e999", "f[1]: number '1e999' is too large for f64 at position 5"),
        ("x1 # note", "f[1]: unexpected character '#' at position 3"),
        ("sin", "f[1]: 'sin' is a function; call it as sin(...) at position 0"),
        ("x1(2)", "f[1]: 'x1' is not a function at position 0"),
        ("w*u", "f[1]: input 'u' cannot appear in an expression (u enters through B) at position 2"),
        ("min(x1 x2)", "f[1]: expected ',' or ')' in min(...), found name 'x2' at position 7"),
        ("cos(x1", "f[1]: unclosed '(' of cos(...) at position 0"),
        ("(x1 2)", "f[1]: expected ')' or an operator, found number 2 at position 4"),
        // Positions count characters, not bytes.
        ("x1 + θ", "f[1]: unexpected character 'θ' (U+03B8, not ASCII) at position 5"),
        ("\"ü\" + omegax", "f[1]: unexpected character '\"' at position 0"),
    ];
    for &(src, want) in cases {
        assert_eq!(f_error(src), want, "{src:?}");
    }
    // Nesting is bounded (the parser recurses), whatever nests.
    let deep = [
        format!("{}x1{}", "(".repeat(250), ")".repeat(250)),
        format!("{}x1", "-".repeat(250)),
        format!("{}x1{}", "sin(".repeat(250), ")".repeat(250)),
        vec!["x1"; 250].join("**"),
    ];
    for src in &deep {
        let msg = f_error(src);
        assert!(msg.starts_with("f[1]: expression nested too deeply (more than 200 levels) at position "), "{msg}");
    }
    // 190 levels are fine, and long flat expressions have no limit.
    assert_eq!(eval(&format!("{}x{}", "(".repeat(190), ")".repeat(190))), 3.0);
    assert_eq!(eval(&vec!["x"; 20_000].join(" + ")), 60_000.0);
}

#[test]
fn errors_name_b_and_a_entries() {
    let base = || ExpressionPlantSpec::new(0.1).states(["x1", "x2"]).inputs(["u"]).f(["x2", "x1"]).b([["0"], ["1"]]).a([["1", "0"]]);
    let spec = base().b([["0"], ["1 +"]]);
    assert_eq!(message(ExpressionPlant::new(&spec)), "B[1][0]: unexpected end of expression at position 3");
    let spec = base().a([["1", "x1"]]);
    assert_eq!(
        message(ExpressionPlant::new(&spec)),
        "A[0][1]: state 'x1' is not allowed in A (A(k) may depend only on k, t and parameters) at position 0"
    );
    let spec = base().a([["1", "0"], ["cos(k", "0"]]);
    assert_eq!(message(ExpressionPlant::new(&spec)), "A[1][0]: unclosed '(' of cos(...) at position 0");
}

#[test]
fn bad_names_values_and_shapes_are_rejected() {
    let base = || ExpressionPlantSpec::new(0.1).states(["x"]).inputs(["u"]).f(["x"]).b([["1"]]).a([["1"]]);
    let err = |spec: ExpressionPlantSpec| ExpressionPlant::new(&spec).unwrap_err();
    let invalid = |spec: ExpressionPlantSpec, what_want: &str, part: &str| match err(spec) {
        IlcError::InvalidParameter { what, message } => {
            assert_eq!(what, what_want, "{message}");
            assert!(message.contains(part), "{message:?} should contain {part:?}");
        }
        other => panic!("{other:?}"),
    };
    invalid(base().states(["k"]), "states", "'k' is reserved");
    invalid(base().states(["t"]), "states", "'t' is reserved");
    invalid(base().states(["sin"]), "states", "collides with the function sin()");
    invalid(base().parameter("max", 1.0), "parameters", "collides with the function max()");
    invalid(base().inputs(["k"]), "inputs", "'k' is reserved");
    // The constants too: a parameter dt would change the expressions' dt, not the step.
    invalid(base().parameter("dt", 0.5), "parameters", "'dt' is reserved (the plant's time step)");
    invalid(base().parameter("e", 1.0), "parameters", "'e' is reserved");
    invalid(base().states(["pi"]), "states", "'pi' is reserved");
    invalid(base().parameter("x", 1.0), "parameters", "name 'x' is used twice (state and parameter)");
    invalid(base().inputs(["x"]), "inputs", "used twice");
    invalid(base().states(["2x"]), "states", "not an identifier");
    invalid(base().states([""]), "states", "not an identifier");
    invalid(base().parameter("a b", 1.0), "parameters", "not an identifier");
    invalid(base().parameter("w", f64::NAN), "parameters", "'w' must be finite");
    invalid(base().parameter("w", f64::INFINITY), "parameters", "must be finite");
    invalid(ExpressionPlantSpec { dt: 0.0, ..base() }, "dt", "> 0");
    invalid(ExpressionPlantSpec { dt: -0.1, ..base() }, "dt", "> 0");
    invalid(ExpressionPlantSpec { dt: f64::NAN, ..base() }, "dt", "> 0");
    invalid(base().states(Vec::<String>::new()).f(Vec::<String>::new()), "states", "at least one state");
    invalid(base().inputs(Vec::<String>::new()), "inputs", "at least one input");
    invalid(base().a(Vec::<Vec<String>>::new()), "A", "at least one output");
    for spec in [base().f(["x", "x"]), base().b([["1", "0"]]), base().b([["1"], ["1"]]), base().a([["1", "0"]])] {
        assert!(matches!(err(spec), IlcError::DimensionMismatch { .. }));
    }
    let mut plant = ExpressionPlant::new(&base().parameter("w", 1.0)).unwrap();
    assert!(plant.set_parameter("nope", 1.0).is_err());
    assert!(plant.set_parameter("w", f64::NAN).is_err());
    assert!(plant.set_parameters(&[1.0, 2.0]).is_err());
    assert!(plant.lanes(&[[f64::NAN; LANES]]).is_err());
}

// ---------------------------------------------------------------------------------------
// Robustness

/// Builds, and when it compiles evaluates everything on a few points; checks lanes
/// against the scalar step. Must never panic.
fn exercise(src: &str, rng: &mut Rng) -> bool {
    let spec = ExpressionPlantSpec::new(0.1).states(["x1", "x2"]).inputs(["u"]).parameter("w", 1.5).f([src, "x1"]).b([["0"], [src]]).a([["1", "0"]]);
    let Ok(plant) = ExpressionPlant::new(&spec) else {
        return false;
    };
    let x = [rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0)];
    let u = [rng.uniform(-1.0, 1.0)];
    let mut next = [0.0; 2];
    plant.step(3, &x, &u, &mut next);
    let mut jac = DMatrix::zeros(2, 2);
    plant.state_jacobian(3, &x, &u, &mut jac);
    let mut b = DMatrix::zeros(2, 1);
    plant.input_matrix(3, &x, &mut b);
    let mut db = vec![DMatrix::zeros(2, 1), DMatrix::zeros(2, 1)];
    plant.input_matrix_jacobian(3, &x, &mut db);
    let xl = [[x[0]; LANES], [x[1]; LANES]];
    let ul = [[u[0]; LANES]];
    let mut nl = [[0.0; LANES]; 2];
    plant.step_lanes(3, &xl, &ul, &mut nl);
    for i in 0..2 {
        for lane in nl[i] {
            assert!(same_bits(lane, next[i]), "{src:?}: lane {lane} vs scalar {}", next[i]);
        }
    }
    true
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let alphabet = b"x12w()+-*/.,e ^%#_sinco atmaxpw0123456789\t";
    let mut compiled = 0;
    for i in 0..4000 {
        let len = rng.below(24);
        let bytes: Vec<u8> =
            if i % 2 == 0 { (0..len).map(|_| rng.next() as u8).collect() } else { (0..len).map(|_| alphabet[rng.below(alphabet.len())]).collect() };
        let src = String::from_utf8_lossy(&bytes);
        if exercise(&src, &mut rng) {
            compiled += 1;
        }
    }
    // Some random strings are valid (e.g. digits).
    assert!(compiled > 0);
}

#[test]
fn random_token_sequences_never_panic() {
    let mut rng = Rng(0xD1B5_4A32_D192_ED03);
    let tokens = [
        "x1", "x2", "w", "k", "t", "dt", "pi", "e", "u", "nope", "1", "2.5", "1e-3", ".5", "3.", "+", "-", "*", "/", "**", "(", ")", ",", "sin",
        "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "atan2", "min", "max", "pow", "(", ")",
    ];
    let mut compiled = 0;
    for _ in 0..4000 {
        let len = 1 + rng.below(16);
        let sep = if rng.below(2) == 0 { " " } else { "" };
        let src: Vec<&str> = (0..len).map(|_| rng.pick(&tokens)).collect();
        if exercise(&src.join(sep), &mut rng) {
            compiled += 1;
        }
    }
    assert!(compiled > 50, "only {compiled} compiled");
}

/// A random expression from the grammar (always valid).
fn random_expr(rng: &mut Rng, depth: usize) -> String {
    let leaves = ["x1", "x2", "w", "k", "t", "dt", "pi", "e", "1", "2.5", "0.3", "1e-2", "0"];
    if depth == 0 || rng.below(4) == 0 {
        return rng.pick(&leaves).to_string();
    }
    let a = random_expr(rng, depth - 1);
    match rng.below(8) {
        0 => format!("-{a}"),
        1 => format!("({a})"),
        2 => format!("{}({a})", rng.pick(&["sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh"])),
        3 => format!("{}({a}, {})", rng.pick(&["atan2", "min", "max", "pow"]), random_expr(rng, depth - 1)),
        _ => format!("{a} {} {}", rng.pick(&["+", "-", "*", "/", "**"]), random_expr(rng, depth - 1)),
    }
}

#[test]
fn random_valid_expressions_compile_and_lanes_match() {
    let mut rng = Rng(0x1234_5678_9ABC_DEF1);
    for _ in 0..1500 {
        let src = random_expr(&mut rng, 5);
        assert!(exercise(&src, &mut rng), "{src:?} should compile");
    }
}

// ---------------------------------------------------------------------------------------
// Derivatives

fn fd_jacobian<P: Plant>(plant: &P, k: usize, x: &[f64], u: &[f64]) -> DMatrix<f64> {
    let p = plant.state_dim();
    let mut out = DMatrix::zeros(p, p);
    for j in 0..p {
        let h = 1e-6 * x[j].abs().max(1.0);
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[j] += h;
        xm[j] -= h;
        let (mut fp, mut fm) = (vec![0.0; p], vec![0.0; p]);
        plant.step(k, &xp, u, &mut fp);
        plant.step(k, &xm, u, &mut fm);
        for i in 0..p {
            out[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
        }
    }
    out
}

#[test]
fn jacobian_matches_central_differences() {
    let plant = ExpressionPlant::new(&rich_spec()).unwrap();
    assert!(plant.input_matrix_depends_on_state());
    let mut rng = Rng(42);
    for trial in 0..200 {
        // Away from the kinks of abs/min/max, where differences straddle two pieces.
        let x = [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5)];
        if (x[0] - 0.2).abs() < 1e-3 || (x[0] - x[1]).abs() < 1e-3 || (x[2] - 0.65).abs() < 1e-3 {
            continue;
        }
        let u = [rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0)];
        let k = trial % 20;
        let mut jac = DMatrix::zeros(3, 3);
        plant.state_jacobian(k, &x, &u, &mut jac);
        let fd = fd_jacobian(&plant, k, &x, &u);
        for (a, b) in jac.iter().zip(fd.iter()) {
            assert!((a - b).abs() <= 1e-7 * (1.0 + b.abs()), "x = {x:?}: exact\n{jac}\nfinite differences\n{fd}");
        }
        // dB/dx against differences of B.
        let mut db = vec![DMatrix::zeros(3, 2); 3];
        plant.input_matrix_jacobian(k, &x, &mut db);
        for l in 0..3 {
            let h = 1e-6;
            let (mut xp, mut xm) = (x, x);
            xp[l] += h;
            xm[l] -= h;
            let (mut bp, mut bm) = (DMatrix::zeros(3, 2), DMatrix::zeros(3, 2));
            plant.input_matrix(k, &xp, &mut bp);
            plant.input_matrix(k, &xm, &mut bm);
            let fd = (bp - bm) / (2.0 * h);
            assert!((&db[l] - &fd).abs().max() < 1e-7, "dB/dx_{l}:\n{}\n{fd}", db[l]);
        }
    }
}

#[test]
fn input_matrix_and_output_matrix_are_the_strings() {
    let plant = ExpressionPlant::new(&rich_spec()).unwrap();
    let (x, k) = ([0.3, -0.2, 0.9], 7);
    let mut b = DMatrix::zeros(3, 2);
    plant.input_matrix(k, &x, &mut b);
    let t = k as f64 * 0.05;
    let want_b = DMatrix::from_row_slice(
        3,
        2,
        &[0.05 * (1.0 + 0.1 * 0.3f64.sin()), 0.0, 0.0, 0.05 * (-0.5 * 0.9 * 0.9f64).exp(), 0.01 * t.cos(), 0.05 * -0.4 * -0.2],
    );
    assert!((&b - &want_b).abs().max() < 1e-16, "{b}\n{want_b}");
    let mut a = DMatrix::zeros(2, 3);
    plant.output_matrix(k, &mut a);
    let want_a = DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.0, (0.1 * k as f64).cos(), t.sin()]);
    assert_eq!(a, want_a);
    let mut y = [0.0; 2];
    plant.output(k, &x, &mut y);
    assert_eq!(y[0], 0.3);
    assert!((y[1] - (want_a[(1, 1)] * -0.2 + want_a[(1, 2)] * 0.9)).abs() < 1e-16);
}

#[test]
fn nonsmooth_derivatives_use_the_documented_subgradients() {
    let jac_at = |src: &str, x: f64| {
        let plant = ExpressionPlant::new(&scalar_spec(src)).unwrap();
        let mut j = DMatrix::zeros(1, 1);
        plant.state_jacobian(0, &[x], &[0.0], &mut j);
        j[(0, 0)]
    };
    assert_eq!(jac_at("abs(x)", 0.0), 0.0);
    assert_eq!(jac_at("abs(x)", -2.0), -1.0);
    assert_eq!(jac_at("abs(x)", 2.0), 1.0);
    // min/max: at a tie, the first argument's derivative.
    assert_eq!(jac_at("min(2*x, 2)", 1.0), 2.0);
    assert_eq!(jac_at("min(2, 2*x)", 1.0), 0.0);
    assert_eq!(jac_at("max(3*x, 3)", 1.0), 3.0);
    assert_eq!(jac_at("max(3*x, 3)", 0.5), 0.0);
    assert_eq!(jac_at("min(3*x, 3)", 0.5), 3.0);
    // Smooth pins.
    assert_eq!(jac_at("x**3", 2.0), 12.0);
    assert_eq!(jac_at("sin(x)", 0.5), 0.5f64.cos());
    assert!((jac_at("pow(2, x)", 1.5) - 2f64.powf(1.5) * 2f64.ln()).abs() < 1e-15);
    assert!((jac_at("x**x", 1.5) - 1.5f64.powf(1.5) * (1.5f64.ln() + 1.0)).abs() < 1e-14);
    assert!((jac_at("atan2(1, x)", 2.0) + 1.0 / 5.0).abs() < 1e-16);
    assert_eq!(jac_at("p*k + t", 3.0), 0.0);
}

#[test]
fn state_dependence_of_b_is_detected() {
    let spec = |b: &str| ExpressionPlantSpec::new(0.1).states(["x"]).inputs(["u"]).parameter("c", 2.0).f(["x"]).b([[b]]).a([["1"]]);
    for (b, depends) in [("1", false), ("c*dt", false), ("cos(t) + k", false), ("x", true), ("c*sin(x)", true)] {
        assert_eq!(ExpressionPlant::new(&spec(b)).unwrap().input_matrix_depends_on_state(), depends, "{b}");
    }
}

// ---------------------------------------------------------------------------------------
// Lanes

#[test]
fn lanes_equal_scalar_bit_for_bit() {
    let plant = ExpressionPlant::new(&rich_spec()).unwrap();
    let mut rng = Rng(7);
    for k in 0..50 {
        let mut x = [[0.0; LANES]; 3];
        let mut u = [[0.0; LANES]; 2];
        for row in x.iter_mut().chain(u.iter_mut()) {
            for v in row.iter_mut() {
                *v = rng.uniform(-2.0, 2.0);
            }
        }
        let mut next = [[0.0; LANES]; 3];
        let mut y = [[0.0; LANES]; 2];
        plant.step_lanes(k, &x, &u, &mut next);
        plant.output_lanes(k, &x, &mut y);
        for l in 0..LANES {
            let (xs, us) = ([x[0][l], x[1][l], x[2][l]], [u[0][l], u[1][l]]);
            let mut n1 = [0.0; 3];
            let mut y1 = [0.0; 2];
            plant.step(k, &xs, &us, &mut n1);
            plant.output(k, &xs, &mut y1);
            for i in 0..3 {
                assert!(same_bits(next[i][l], n1[i]), "k {k} lane {l} state {i}");
            }
            for i in 0..2 {
                assert!(same_bits(y[i][l], y1[i]), "k {k} lane {l} output {i}");
            }
        }
    }
}

#[test]
fn per_lane_parameters_equal_separate_plants() {
    let base = ExpressionPlant::new(&single_link_raw(&SingleLinkParams::REPRODUCTION)).unwrap();
    let n_params = base.spec().parameters.len();
    // Lane l scales every parameter by (1 + l/100).
    let values: Vec<[f64; LANES]> = base.spec().parameters.iter().map(|(_, v)| std::array::from_fn(|l| v * (1.0 + l as f64 / 100.0))).collect();
    let lanes = base.lanes(&values).unwrap();
    let x = [std::array::from_fn(|l| 0.1 * l as f64), std::array::from_fn(|l| 1.0 - 0.05 * l as f64)];
    let u = [std::array::from_fn(|l| 0.3 - 0.02 * l as f64)];
    let (mut next, mut y) = ([[0.0; LANES]; 2], [[0.0; LANES]; 2]);
    lanes.step_lanes(4, &x, &u, &mut next);
    lanes.output_lanes(4, &x, &mut y);
    for l in 0..LANES {
        let mut plant = base.clone();
        let lane_values: Vec<f64> = (0..n_params).map(|i| values[i][l]).collect();
        plant.set_parameters(&lane_values).unwrap();
        let (mut n1, mut y1) = ([0.0; 2], [0.0; 2]);
        plant.step(4, &[x[0][l], x[1][l]], &[u[0][l]], &mut n1);
        plant.output(4, &[x[0][l], x[1][l]], &mut y1);
        for i in 0..2 {
            assert!(same_bits(next[i][l], n1[i]) && same_bits(y[i][l], y1[i]), "lane {l}");
        }
        // And a plant built from scratch with those values is the same plant.
        let mut spec = base.spec().clone();
        for (p, v) in spec.parameters.iter_mut().zip(&lane_values) {
            p.1 = *v;
        }
        assert_eq!(ExpressionPlant::new(&spec).unwrap(), plant);
    }
}

#[test]
fn large_programs_use_the_heap_fallback_and_still_match() {
    // Enough constants and temporaries to exceed the stack register files.
    let f = (0..300).map(|i| format!("{}*sin(x1 + {i}.5)", i + 1)).collect::<Vec<_>>().join(" + ");
    let spec = ExpressionPlantSpec::new(0.1).states(["x1"]).inputs(["u"]).f([f.as_str()]).b([["1"]]).a([["1"]]);
    let plant = ExpressionPlant::new(&spec).unwrap();
    assert!(plant.step_program_size().registers > 256, "{:?}", plant.step_program_size());
    let want: f64 =
        (0..300).map(|i| (i + 1) as f64 * (0.4 + i as f64 + 0.5).sin()).fold(None, |acc: Option<f64>, v| Some(acc.map_or(v, |a| a + v))).unwrap();
    let mut next = [0.0];
    plant.step(0, &[0.4], &[0.25], &mut next);
    assert!(same_bits(next[0], want + 0.25), "{} vs {}", next[0], want + 0.25);
    let mut nl = [[0.0; LANES]];
    plant.step_lanes(0, &[[0.4; LANES]], &[[0.25; LANES]], &mut nl);
    assert!(nl[0].iter().all(|&v| same_bits(v, next[0])));
    // From several threads at once (thread-local scratch).
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                let mut n = [0.0];
                for _ in 0..100 {
                    plant.step(0, &[0.4], &[0.25], &mut n);
                    assert!(same_bits(n[0], next[0]));
                }
            });
        }
    });
}

// ---------------------------------------------------------------------------------------
// The paper's single link

fn learn_single_link<P: Plant>(plant: &P, builtin: &SingleLink) -> LearningResult {
    let (reference, x0) = single_link_reference(builtin, 60, PI / 2.0).unwrap();
    let setup = LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; 60],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance: Disturbance::default(),
        region: None,
    };
    learn(plant, &setup, &RunOptions { trials: 50, keep_history: true, alpha: 1.0 }).unwrap()
}

#[test]
fn single_link_with_derived_constants_is_bit_identical() {
    let params = SingleLinkParams::REPRODUCTION;
    let builtin = SingleLink::new(params).unwrap();
    let spec = ExpressionPlantSpec::single_link(&builtin);
    // Its constants are the physical ones derived as eqs. (21)-(26) say, bit for bit.
    let p = &params;
    let derived = [
        ("inv_n", 1.0 / p.n),
        ("dt_over_j", p.dt / (p.jm + p.jl / (p.n * p.n))),
        ("damping", p.bm + p.bl / (p.n * p.n)),
        ("gravity_torque", p.mass * p.gravity * p.length / p.n),
    ];
    let given: Vec<(&str, u64)> = spec.parameters.iter().map(|(name, v)| (name.as_str(), v.to_bits())).collect();
    assert_eq!(given, derived.map(|(name, v)| (name, v.to_bits())));
    let plant = ExpressionPlant::new(&spec).unwrap();
    assert_eq!((plant.state_dim(), plant.input_dim(), plant.output_dim()), (2, 1, 2));
    assert!(!plant.input_matrix_depends_on_state());
    // The step and output, bit for bit, on a grid of states.
    let mut rng = Rng(3);
    for k in 0..200 {
        let x = [rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0)];
        let u = [rng.uniform(-5.0, 5.0)];
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        builtin.step(k, &x, &u, &mut a);
        plant.step(k, &x, &u, &mut b);
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "x = {x:?}, u = {u:?}");
        builtin.output(k, &x, &mut a);
        plant.output(k, &x, &mut b);
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
        let (mut ja, mut jb) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
        builtin.state_jacobian(k, &x, &u, &mut ja);
        plant.state_jacobian(k, &x, &u, &mut jb);
        assert!((&ja - &jb).abs().max() < 1e-15, "{ja}\n{jb}");
    }
    let (mut ba, mut bb) = (DMatrix::zeros(2, 1), DMatrix::zeros(2, 1));
    builtin.input_matrix(0, &[0.0, 0.0], &mut ba);
    plant.input_matrix(0, &[0.0, 0.0], &mut bb);
    assert_eq!(ba, bb);
    let (mut aa, mut ab) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
    builtin.output_matrix(0, &mut aa);
    plant.output_matrix(0, &mut ab);
    assert_eq!(aa, ab);

    // Lanes: the built-in's bits in every lane.
    let xl: [[f64; LANES]; 2] = [std::array::from_fn(|l| 0.3 * l as f64 - 2.0), std::array::from_fn(|l| 1.5 - 0.2 * l as f64)];
    let ul = [std::array::from_fn(|l| 0.1 * l as f64 - 0.7)];
    let (mut nl, mut yl) = ([[0.0; LANES]; 2], [[0.0; LANES]; 2]);
    plant.step_lanes(5, &xl, &ul, &mut nl);
    plant.output_lanes(5, &xl, &mut yl);
    for l in 0..LANES {
        let (mut a, mut y) = ([0.0; 2], [0.0; 2]);
        builtin.step(5, &[xl[0][l], xl[1][l]], &[ul[0][l]], &mut a);
        builtin.output(5, &[xl[0][l], xl[1][l]], &mut y);
        assert_eq!([nl[0][l], nl[1][l]].map(f64::to_bits), a.map(f64::to_bits), "lane {l}");
        assert_eq!([yl[0][l], yl[1][l]].map(f64::to_bits), y.map(f64::to_bits), "lane {l}");
    }

    // The whole learning run of the paper, every signal of every trial.
    let want = learn_single_link(&builtin, &builtin);
    let got = learn_single_link(&plant, &builtin);
    assert_eq!(got, want);
    assert!(got.max_abs_error[2 * 49] < 1e-10);
}

fn assert_close(what: &str, got: &[f64], want: &[f64], rel: f64) {
    assert_eq!(got.len(), want.len(), "{what}");
    let scale = want.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= rel * scale.max(f64::MIN_POSITIVE), "{what}[{i}]: {g} vs {w} (scale {scale})");
    }
}

#[test]
fn single_link_with_raw_constants_matches_to_1e12() {
    let params = SingleLinkParams::REPRODUCTION;
    let builtin = SingleLink::new(params).unwrap();
    let plant = ExpressionPlant::new(&single_link_raw(&params)).unwrap();
    assert!(!plant.input_matrix_depends_on_state());
    let want = learn_single_link(&builtin, &builtin);
    let got = learn_single_link(&plant, &builtin);
    let (hg, hw) = (got.history.as_ref().unwrap(), want.history.as_ref().unwrap());
    assert_close("u", &hg.u, &hw.u, 1e-12);
    assert_close("x", &hg.x, &hw.x, 1e-12);
    assert_close("y", &hg.y, &hw.y, 1e-12);
    assert_close("next_input", &got.next_input, &want.next_input, 1e-12);
    // Errors converge to rounding level in both; compare the early (large) trials
    // relatively and the late ones absolutely.
    assert_close("max_abs_error", &got.max_abs_error[..20], &want.max_abs_error[..20], 1e-12);
    assert!(got.max_abs_error[2 * 49] < 1e-10);
}

#[test]
fn plants_run_in_parallel() {
    use rayon::prelude::*;
    let params = SingleLinkParams::REPRODUCTION;
    let builtin = SingleLink::new(params).unwrap();
    let plant = ExpressionPlant::new(&ExpressionPlantSpec::single_link(&builtin)).unwrap();
    let want = learn_single_link(&plant, &builtin);
    let all: Vec<LearningResult> = (0..4).into_par_iter().map(|_| learn_single_link(&plant, &builtin)).collect();
    assert!(all.iter().all(|r| *r == want));
}

#[test]
fn very_large_plants_fall_back_to_finite_differences() {
    // p^2 (1 + r) above MAX_DERIVATIVE_ENTRIES: no symbolic Jacobian is built.
    let p = 1100;
    assert!(p * p * 2 > ilc_expr::MAX_DERIVATIVE_ENTRIES);
    let states: Vec<String> = (0..p).map(|i| format!("x{i}")).collect();
    let f: Vec<String> = (0..p).map(|i| format!("x{i} + dt*sin(x{})", (i + 1) % p)).collect();
    let b: Vec<Vec<&str>> = (0..p).map(|i| vec![if i == 0 { "1" } else { "0" }]).collect();
    let a: Vec<Vec<String>> = vec![(0..p).map(|j| if j == 0 { "1".to_string() } else { "0".to_string() }).collect()];
    let spec = ExpressionPlantSpec::new(0.01).states(states).inputs(["u"]).f(f).b(b).a(a);
    let plant = ExpressionPlant::new(&spec).unwrap();
    let x: Vec<f64> = (0..p).map(|i| (i as f64 * 0.01).sin()).collect();
    let mut next = vec![0.0; p];
    plant.step(0, &x, &[0.5], &mut next);
    assert_eq!(next[0], x[0] + 0.01 * x[1].sin() + 0.5);
    let mut jac = DMatrix::zeros(p, p);
    plant.state_jacobian(0, &x, &[0.5], &mut jac);
    for i in [0, 1, 500, p - 1] {
        assert!((jac[(i, i)] - 1.0).abs() < 1e-8);
        assert!((jac[(i, (i + 1) % p)] - 0.01 * x[(i + 1) % p].cos()).abs() < 1e-8);
    }
    let mut db = vec![DMatrix::zeros(p, 1); p];
    plant.input_matrix_jacobian(0, &x, &mut db);
    assert!(db.iter().all(|m| m.iter().all(|&v| v == 0.0)));
}

#[test]
fn whitespace_is_pythons_and_line_breaks_are_allowed() {
    // Space, tab, form feed and line breaks separate tokens; a Unicode space (what a
    // copy from a web page or a PDF brings) is refused, as Python refuses it.
    assert_eq!(eval("x\t*\x0c2\n+\r\n1"), 7.0);
    assert_eq!(f_error("x1\u{a0}+ 1"), "f[1]: unexpected character '\\u{a0}' (U+00A0, not ASCII) at position 2");
    assert_eq!(f_error("x1 +\u{2003}1"), "f[1]: unexpected character '\\u{2003}' (U+2003, not ASCII) at position 4");
}

/// The engine's per-step form of law (3) on an expression plant gives the general
/// engine's numbers bit for bit (tests/core_engine.rs checks the core's own plants), with
/// and without noise and history, constant and time-varying gains.
#[test]
fn the_per_step_form_gives_the_general_engines_numbers() {
    use ilc_core::{learn_general, learn_until_stopped};
    use std::sync::atomic::AtomicBool;
    let builtin = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let plant = ExpressionPlant::new(&ExpressionPlantSpec::single_link(&builtin)).unwrap();
    let (reference, x0) = single_link_reference(&builtin, 60, PI / 2.0).unwrap();
    let constant = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let varying = LearningGain::TimeVarying((0..60).map(|k| DMatrix::from_row_slice(1, 2, &[1.5 + 0.01 * k as f64, 2.0])).collect());
    let noisy = Disturbance::uniform(1e-3, 1e-4, 1e-3, 7);
    let cancel = AtomicBool::new(false);
    for gain in [constant, varying] {
        for disturbance in [Disturbance::default(), noisy.clone()] {
            let setup = LearningSetup {
                reference: reference.clone(),
                x0: x0.to_vec(),
                u0: (0..60).map(|k| 0.01 * k as f64).collect(),
                law: Arc::new(PType::new(gain.clone())),
                disturbance,
                region: None,
            };
            for (keep_history, alpha) in [(false, 1.0), (true, 1.2)] {
                let options = RunOptions { trials: 7, keep_history, alpha };
                let fast = learn_until_stopped(&plant, &setup, &options, &cancel);
                assert_eq!(fast, learn_general(&plant, &setup, &options, &cancel), "history {keep_history}, alpha {alpha}");
            }
        }
    }
}

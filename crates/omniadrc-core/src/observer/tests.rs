//! Tests of the gain design and the runtime observer.

use super::*;
use crate::angle::{body_to_world, wrap_angle, Pose};
use crate::stability::{characteristic_polynomial, eigenvalues, MAX_CLOSED_LOOP_ORDER};
use nalgebra::Vector3;
use nalgebra::{Complex, ComplexField};
use proptest::prelude::*;

type C64 = Complex<f64>;

/// Designs exercised by the tests: both paper cases, a complex pair (ζ < 1), a critically
/// damped pair and an overdamped one, slow and fast.
const DESIGNS: [(f64, f64, f64); 6] = [
    (1.5, 5.0, 130.0),
    (1.0, 2.0, 20.0),
    (0.7, 3.0, 15.0),
    (0.3, 10.0, 40.0),
    (2.0, 1.0, 5.0),
    (0.9, 20.0, 8.0),
];

fn design(p: usize, (z, wn, pd): (f64, f64, f64)) -> ObserverDesign {
    ObserverDesign::new(p, z, wn, pd).unwrap()
}

/// The requested poles, as complex numbers, independently of `continuous_poles`.
fn requested_poles(d: &ObserverDesign) -> ([C64; 7], usize) {
    let (z, wn) = (d.damping, d.natural_frequency);
    // Roots of s² + 2ζω s + ω² by the quadratic formula, in complex arithmetic.
    let disc = C64::new(z * z - 1.0, 0.0).sqrt() * wn;
    let mut out = [C64::new(0.0, 0.0); 7];
    out[0] = C64::new(-z * wn, 0.0) + disc;
    out[1] = C64::new(-z * wn, 0.0) - disc;
    for o in out.iter_mut().take(d.extended_states + 1).skip(2) {
        *o = C64::new(-d.extra_pole, 0.0);
    }
    (out, d.extended_states + 1)
}

/// Descending coefficients of Π (x − r_k), complex arithmetic, returned as real parts
/// (the imaginary parts must vanish for conjugate-closed root sets; checked).
fn poly_from_roots(roots: &[C64]) -> [f64; 8] {
    let mut c = [C64::new(0.0, 0.0); 8];
    c[0] = C64::new(1.0, 0.0);
    for (k, r) in roots.iter().enumerate() {
        for i in (1..=k + 1).rev() {
            let prev = c[i - 1];
            c[i] -= r * prev;
        }
    }
    let mut out = [0.0; 8];
    for (o, v) in out.iter_mut().zip(c.iter()) {
        assert!(
            v.im.abs() <= 1e-9 * (1.0 + v.re.abs()),
            "imaginary part {v}"
        );
        *o = v.re;
    }
    out
}

fn to8(m: &[[f64; 7]; 7]) -> [[f64; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER] {
    let mut out = [[0.0; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER];
    for (o, r) in out.iter_mut().zip(m.iter()) {
        o[..7].copy_from_slice(r);
    }
    out
}

/// Companion matrix A − L_c C of one axis from the continuous gains.
fn continuous_error_matrix(g: &ObserverGains) -> [[f64; 7]; 7] {
    let mut m = [[0.0; 7]; 7];
    for i in 0..g.len {
        m[i][0] = -g.gains[i];
        if i + 1 < g.len {
            m[i][i + 1] = 1.0;
        }
    }
    m
}

/// Eigenvalues of the leading n × n block (balancing + nalgebra's real Schur form).
fn eig7(m: &[[f64; 7]; 7], n: usize) -> [C64; 7] {
    let e = eigenvalues(&to8(m), n).expect("eigenvalues");
    core::array::from_fn(|k| C64::new(e[k].0, e[k].1))
}

#[test]
fn paper_gain_sets_exactly() {
    let g = ObserverDesign::paper_simulation()
        .continuous_gains()
        .unwrap();
    assert_eq!(g.as_slice(), &[275.0, 20825.0, 260000.0, 422500.0]);
    let g = ObserverDesign::paper_experiment()
        .continuous_gains()
        .unwrap();
    assert_eq!(
        g.as_slice(),
        &[84.0, 2724.0, 41920.0, 297600.0, 768000.0, 640000.0]
    );
    assert_eq!(g.gains[6], 0.0);
}

#[test]
fn p_equal_one_is_the_quadratic() {
    let g = design(1, (0.5, 4.0, 99.0)).continuous_gains().unwrap();
    assert_eq!(g.as_slice(), &[4.0, 16.0]);
}

#[test]
fn invalid_parameters_are_named() {
    assert_eq!(
        ObserverDesign::new(0, 1.0, 1.0, 1.0),
        Err(ObserverError::InvalidExtendedStates { value: 0 })
    );
    assert_eq!(
        ObserverDesign::new(7, 1.0, 1.0, 1.0),
        Err(ObserverError::InvalidExtendedStates { value: 7 })
    );
    assert_eq!(
        ObserverDesign::new(3, 0.0, 1.0, 1.0),
        Err(ObserverError::InvalidDamping { value: 0.0 })
    );
    assert!(matches!(
        ObserverDesign::new(3, f64::NAN, 1.0, 1.0),
        Err(ObserverError::InvalidDamping { .. })
    ));
    assert_eq!(
        ObserverDesign::new(3, 1.0, -2.0, 1.0),
        Err(ObserverError::InvalidNaturalFrequency { value: -2.0 })
    );
    assert_eq!(
        ObserverDesign::new(3, 1.0, 1.0, f64::INFINITY),
        Err(ObserverError::InvalidExtraPole {
            value: f64::INFINITY
        })
    );
    let d = ObserverDesign::paper_simulation();
    assert_eq!(
        d.discrete_gains(0.0, Discretization::Exact),
        Err(ObserverError::InvalidSampleTime { value: 0.0 })
    );
    assert!(matches!(
        ExtendedStateObserver::new(&d, f32::NAN, Discretization::Euler),
        Err(ObserverError::InvalidSampleTime { .. })
    ));
    let bad = ObserverDesign {
        extended_states: 9,
        ..d
    };
    assert!(bad.continuous_gains().is_err());
    assert!(ExtendedStateObserver::new(&bad, 0.005, Discretization::Exact).is_err());
    let msg = format!("{}", ObserverError::InvalidNaturalFrequency { value: -2.0 });
    assert!(msg.contains("natural_frequency"), "{msg}");
    let msg = format!("{}", ObserverError::InvalidExtendedStates { value: 7 });
    assert!(
        msg.contains("extended_states") && msg.contains('7'),
        "{msg}"
    );
    assert_eq!(Discretization::default(), Discretization::Exact);
}

#[test]
fn continuous_poles_are_the_requested_ones() {
    for p in 1..=MAX_EXTENDED_STATES {
        for &params in &DESIGNS {
            let d = design(p, params);
            let poles = d.continuous_poles().unwrap();
            let (want, n) = requested_poles(&d);
            // Same multiset (order: pair first, then p_d).
            for &(re, im) in poles.iter().take(n) {
                let got = C64::new(re, im);
                let close = want
                    .iter()
                    .take(n)
                    .any(|w| (got - w).modulus() <= 1e-9 * w.modulus());
                assert!(close, "p={p} {params:?}: pole {got} not requested");
            }
            for &unused in poles.iter().skip(n) {
                assert_eq!(unused, (0.0, 0.0));
            }
            if params.0 < 1.0 {
                assert!(
                    poles[0].1 > 0.0 && poles[1].1 < 0.0,
                    "complex pair expected"
                );
            }
        }
    }
}

#[test]
fn continuous_error_dynamics_have_the_requested_poles() {
    for p in 1..=MAX_EXTENDED_STATES {
        for &params in &DESIGNS {
            let d = design(p, params);
            let g = d.continuous_gains().unwrap();
            assert_eq!(g.len, p + 1);
            let m = continuous_error_matrix(&g);
            let n = p + 1;
            // det(sI − M) from the matrix (Faddeev–LeVerrier) ...
            let (c, deg) = characteristic_polynomial(&to8(&m), n);
            assert_eq!(deg, n);
            let (want, _) = requested_poles(&d);
            // ... vanishes at each requested pole (relative to the size of its terms).
            for s in want.iter().take(n) {
                let (mut val, mut scale) = (C64::new(0.0, 0.0), 0.0);
                for (k, &ck) in c.iter().take(n + 1).enumerate() {
                    let term = s.powi((n - k) as i32) * ck;
                    val += term;
                    scale += term.modulus();
                }
                assert!(
                    val.modulus() <= 1e-12 * scale,
                    "p={p} {params:?} s={s}: {val}"
                );
            }
            // Numerical eigenvalues match the requested poles (repeated poles split by
            // about ε^(1/m), hence the looser tolerance).
            let eig = eig7(&m, n);
            for w in want.iter().take(n) {
                let best = eig
                    .iter()
                    .take(n)
                    .map(|e| (e - w).modulus())
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    best <= 2e-2 * w.modulus(),
                    "p={p} {params:?}: {w} missing ({best})"
                );
            }
        }
    }
}

#[test]
fn exact_discretisation_places_poles_at_exp_s_t() {
    for &ts in &[0.005f64, 0.01] {
        for p in 1..=MAX_EXTENDED_STATES {
            for &params in &DESIGNS {
                let d = design(p, params);
                let obs = ExtendedStateObserver::new(&d, ts as f32, Discretization::Exact).unwrap();
                let ts = f64::from(obs.sample_time());
                let (m, n) = obs.error_transition();
                assert_eq!(n, p + 1);
                let (c, _) = characteristic_polynomial(&to8(&m), n);
                let (s, _) = requested_poles(&d);
                let mut z = [C64::new(0.0, 0.0); 7];
                for k in 0..n {
                    z[k] = (s[k] * ts).exp();
                }
                let want = poly_from_roots(&z[..n]);
                for k in 0..=n {
                    assert!(
                        (c[k] - want[k]).abs() <= 1e-8,
                        "T={ts} p={p} {params:?} coeff {k}: {} vs {}",
                        c[k],
                        want[k]
                    );
                }
            }
        }
    }
}

#[test]
fn euler_error_transition_is_identity_plus_t_continuous() {
    for p in 1..=MAX_EXTENDED_STATES {
        for &params in &DESIGNS {
            let d = design(p, params);
            let obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Euler).unwrap();
            let ts = f64::from(obs.sample_time());
            let lc = d.continuous_gains().unwrap();
            let a_lc = continuous_error_matrix(&lc);
            let (m, n) = obs.error_transition();
            assert_eq!(n, p + 1);
            for i in 0..7 {
                for j in 0..7 {
                    let want = if i < n && j < n {
                        f64::from(u8::from(i == j)) + ts * a_lc[i][j]
                    } else {
                        0.0
                    };
                    assert!(
                        (m[i][j] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                        "p={p} ({i},{j}): {} vs {want}",
                        m[i][j]
                    );
                }
            }
            let g = obs.gains();
            for k in 0..n {
                assert!((g.gains[k] - ts * lc.gains[k]).abs() <= 1e-9 * lc.gains[k]);
            }
        }
    }
}

#[test]
fn exact_and_euler_gains_differ_where_they_should() {
    // At T = 0.005 the fast pole p_d = 130 is far from Euler's regime: the exact gains must
    // not simply be T·L_c (guards against a silent fallback).
    let d = ObserverDesign::paper_simulation();
    let e = d.discrete_gains(0.005, Discretization::Exact).unwrap();
    let f = d.discrete_gains(0.005, Discretization::Euler).unwrap();
    assert!((e.gains[0] - f.gains[0]).abs() > 0.05 * f.gains[0]);
    // For a slow design and a tiny step they agree to first order.
    let d = design(2, (1.0, 1.0, 2.0));
    let e = d.discrete_gains(1e-5, Discretization::Exact).unwrap();
    let f = d.discrete_gains(1e-5, Discretization::Euler).unwrap();
    for k in 0..3 {
        assert!((e.gains[k] - f.gains[k]).abs() <= 1e-3 * f.gains[k], "{k}");
    }
}

/// Exact discrete gains `(p, ζ, ω_n, p_d, T_s, [l_ξ, l_0, …])` of every test design at 200 and
/// 100 Hz, as computed by the gain design before it moved to nalgebra's LU (hand-written
/// Gaussian elimination with partial pivoting), printed with Rust's shortest round-trip `{:?}`.
/// `(p, ζ, ω_n, p_d, T_s, gains)`.
type GainRow = (usize, f64, f64, f64, f32, &'static [f64]);

#[rustfmt::skip]
const REFERENCE_EXACT_GAINS: [GainRow; 72] = [
    (1, 1.5, 5.0, 130.0, 0.005, &[0.07285861834596709, 0.12042124864586293]),
    (1, 1.0, 2.0, 20.0, 0.005, &[0.01990033205907713, 0.01980116124566709]),
    (1, 0.7, 3.0, 15.0, 0.005, &[0.021003684737349124, 0.044529954283512925]),
    (1, 0.3, 10.0, 40.0, 0.005, &[0.032016824847892505, 0.4924718204346269]),
    (1, 2.0, 1.0, 5.0, 0.005, &[0.019826077860761765, 0.004950321250652487]),
    (1, 0.9, 20.0, 8.0, 0.005, &[0.17387382003486565, 1.8288070022153498]),
    (2, 1.5, 5.0, 130.0, 0.005, &[0.55081283400034, 7.0562602396364555, 11.511168946225402]),
    (2, 1.0, 2.0, 20.0, 0.005, &[0.11506291200064832, 0.3976123930036247, 0.37686592641895705]),
    (2, 0.7, 3.0, 15.0, 0.005, &[0.09326019685354502, 0.3464517716191457, 0.6435158506277604]),
    (2, 0.3, 10.0, 40.0, 0.005, &[0.21328606810989895, 1.6085699716359467, 17.85399924267749]),
    (2, 2.0, 1.0, 5.0, 0.005, &[0.04451616528743221, 0.10279073064872432, 0.024444773440126168]),
    (2, 0.9, 20.0, 8.0, 0.005, &[0.21308438002352975, 3.156490729545829, 14.341709654172975]),
    (3, 1.5, 5.0, 130.0, 0.005, &[1.028767049654712, 58.024932383270674, 683.2741438180219, 1100.3623695866422]),
    (3, 1.0, 2.0, 20.0, 0.005, &[0.2102254919422194, 2.568645186838145, 7.926498555635522, 7.172706930342149]),
    (3, 0.7, 3.0, 15.0, 0.005, &[0.16551670896974083, 1.6816857864619383, 5.626946183842108, 9.299642379432978]),
    (3, 0.3, 10.0, 40.0, 0.005, &[0.39455531137190514, 9.196567338670105, 74.55266237868746, 647.2762008518672]),
    (3, 2.0, 1.0, 5.0, 0.005, &[0.06920625271410263, 0.3213436335447902, 0.531725438262464, 0.1207087213704235]),
    (3, 0.9, 20.0, 8.0, 0.005, &[0.25229494001219377, 4.765872766478585, 38.8140907949943, 112.4692958608751]),
    (4, 1.5, 5.0, 130.0, 0.005, &[1.5067212653090722, 142.63508611620043, 6066.858732690374, 66152.15390992988, 105184.5690093313]),
    (4, 1.0, 2.0, 20.0, 0.005, &[0.30538807188378725, 6.447860155526086, 56.43741161447059, 157.69263414550602, 136.51466238256828]),
    (4, 0.7, 3.0, 15.0, 0.005, &[0.23777322108593418, 4.01303089243418, 29.726484838726776, 90.28036535786293, 134.39194745705015]),
    (4, 0.3, 10.0, 40.0, 0.005, &[0.5758245546339058, 22.672819677655582, 401.2554659293553, 3291.4315662201334, 23466.25394649628]),
    (4, 2.0, 1.0, 5.0, 0.005, &[0.09389634014077204, 0.6591237961215746, 2.111963022991658, 2.744888137153762, 0.5960617900824845]),
    (4, 0.9, 20.0, 8.0, 0.005, &[0.2915055000008547, 6.651595850985356, 75.42947600760974, 414.6487577327912, 881.9968341612864]),
    (5, 1.5, 5.0, 130.0, 0.005, &[1.9846754809635225, 253.78551663447254, 18264.80086752713, 630300.405121337, 6403588.173435525, 10054681.860699879]),
    (5, 1.0, 2.0, 20.0, 0.005, &[0.4005506518253793, 11.95560394419329, 176.47730369301996, 1224.3407910475516, 3131.3067663443994, 2598.2175525103903]),
    (5, 0.7, 3.0, 15.0, 0.005, &[0.3100297332021465, 7.305074857655187, 86.64876119946496, 516.6091713096564, 1434.2054925958842, 1942.138719360198]),
    (5, 0.3, 10.0, 40.0, 0.005, &[0.7570937978959491, 41.524039590785875, 1187.1134181270393, 17541.94154866274, 140666.46341761522, 850742.0380307066]),
    (5, 2.0, 1.0, 5.0, 0.005, &[0.11858642756744898, 1.1146703907271693, 5.340683888286039, 13.139919074136555, 14.143009300742632, 2.943363607556322]),
    (5, 0.9, 20.0, 8.0, 0.005, &[0.33071605998953646, 8.808440622608948, 126.11999522434566, 998.0602745705685, 4116.427109816662, 6916.718109739689]),
    (6, 1.5, 5.0, 130.0, 0.005, &[2.462629696617727, 386.4902543004057, 38285.025602340604, 2226896.04993501, 65126228.055633634, 619776249.3130897, 961135537.9599674]),
    (6, 1.0, 2.0, 20.0, 0.005, &[0.49571323176690746, 19.017225204451957, 395.67406062103487, 4525.016415708968, 26284.704374826, 62071.238436586085, 49450.618214575086]),
    (6, 0.7, 3.0, 15.0, 0.005, &[0.38228624531830857, 11.524097483326772, 189.10169438535772, 1750.1756430192797, 8848.124157140379, 22598.11040824362, 28066.43460868749]),
    (6, 0.3, 10.0, 40.0, 0.005, &[0.9383630411578785, 65.29774543604728, 2586.251018943892, 59000.08984586386, 763944.375486378, 5873336.144505571, 30842673.778384984]),
    (6, 2.0, 1.0, 5.0, 0.005, &[0.14327651499410624, 1.6865465443858525, 10.779150092430228, 39.35024270896017, 78.85359510689585, 72.74545643846966, 14.534381284676394]),
    (6, 0.9, 20.0, 8.0, 0.005, &[0.36992661997816667, 11.231321604525737, 192.74046283209685, 1967.6074263328512, 11862.737035859931, 39062.59706178566, 54241.67928571594]),
    (1, 1.5, 5.0, 130.0, 0.01, &[0.14161307088419325, 0.23210502468789537]),
    (1, 1.0, 2.0, 20.0, 0.01, &[0.03960265251012349, 0.039209253022334856]),
    (1, 0.7, 3.0, 15.0, 0.01, &[0.04201151423503421, 0.0881295727378468]),
    (1, 0.3, 10.0, 40.0, 0.01, &[0.06793329071671461, 0.9697825780731286]),
    (1, 2.0, 1.0, 5.0, 0.01, &[0.03930858556958258, 0.009802558310953597]),
    (1, 0.9, 20.0, 8.0, 0.01, &[0.3358036043895978, 3.3479936822904954]),
    (2, 1.5, 5.0, 130.0, 0.01, &[0.8690812699311523, 10.449581306566936, 16.884902807352304]),
    (2, 1.0, 2.0, 20.0, 0.01, &[0.22087189577212993, 0.7535298384237907, 0.7107431783090657]),
    (2, 0.7, 3.0, 15.0, 0.01, &[0.18130353492422804, 0.6671785836843026, 1.2275746543514288]),
    (2, 0.3, 10.0, 40.0, 0.01, &[0.39761323868794707, 3.0495480680914655, 31.971787702880814]),
    (2, 2.0, 1.0, 5.0, 0.01, &[0.08807916000578685, 0.2012737542464496, 0.04780764104554357]),
    (2, 0.9, 20.0, 8.0, 0.01, &[0.4126872563523013, 5.80107149424764, 25.740598679602492]),
    (3, 1.5, 5.0, 130.0, 0.01, &[1.5965494689781106, 69.88184832362808, 770.9171142686888, 1228.3230110899106]),
    (3, 1.0, 2.0, 20.0, 0.01, &[0.40214113903413623, 4.68906953979609, 14.305503903214888, 12.883588096542397]),
    (3, 0.7, 3.0, 15.0, 0.01, &[0.32059555561342173, 3.14626838015162, 10.435344493190463, 17.09913579734038]),
    (3, 0.3, 10.0, 40.0, 0.01, &[0.7272931866591792, 15.664155835434697, 127.23904613926885, 1054.0457542030617]),
    (3, 2.0, 1.0, 5.0, 0.01, &[0.13684973444199108, 0.6259347114803684, 1.0282655212815024, 0.2331606168346475]),
    (3, 0.9, 20.0, 8.0, 0.01, &[0.4895709083150046, 8.752607315618317, 69.3518402388596, 197.903127442898]),
    (4, 1.5, 5.0, 130.0, 0.01, &[2.324017668025052, 161.07468449546573, 5574.935258395565, 56863.30977340393, 89356.59486982605]),
    (4, 1.0, 2.0, 20.0, 0.01, &[0.5834103822961368, 11.555820611421412, 98.00928674292098, 271.0306814620412, 233.53983169598283]),
    (4, 0.7, 3.0, 15.0, 0.01, &[0.4598875763026108, 7.393995016509425, 53.53555820335325, 161.26427456210877, 238.17732304872249]),
    (4, 0.3, 10.0, 40.0, 0.01, &[1.0569731346304017, 37.09443212569216, 622.9703661618071, 5075.113184372317, 34749.77571721402]),
    (4, 2.0, 1.0, 5.0, 0.01, &[0.18562030887819328, 1.2781369356128605, 4.055920059435342, 5.242385054901292, 1.1371377473095445]),
    (4, 0.9, 20.0, 8.0, 0.01, &[0.5664545602777025, 12.184584477226183, 133.99175142674557, 723.4976565643149, 1521.551551274344]),
    (5, 1.5, 5.0, 130.0, 0.01, &[3.0514858670721097, 274.9307941057446, 15299.28440224661, 441793.1753512707, 4193479.6020301334, 6500408.259587935]),
    (5, 1.0, 2.0, 20.0, 0.01, &[0.7646796255581804, 21.09870426862479, 298.6386838262997, 2023.1081599512222, 5125.325800168811, 4233.358950929909]),
    (5, 0.7, 3.0, 15.0, 0.01, &[0.5991795969918345, 13.29111406943982, 152.8181921683364, 895.7681328157839, 2467.871939825606, 3317.620135134728]),
    (5, 0.3, 10.0, 40.0, 0.01, &[1.3866530826016947, 65.9972072640496, 1744.6033223776135, 24786.162828529432, 196337.93238900267, 1145630.4506532145]),
    (5, 2.0, 1.0, 5.0, 0.01, &[0.23439088331441016, 2.1524149698820474, 10.190775740751175, 24.89554976408503, 26.676821942543466, 5.545886238898317]),
    (5, 0.9, 20.0, 8.0, 0.01, &[0.6433382122404385, 16.07988107493511, 222.56675543908042, 1725.9601122002284, 7025.57465796313, 11698.244252625656]),
    (6, 1.5, 5.0, 130.0, 0.01, &[3.778954066118832, 406.1855355979648, 30002.573209814444, 1396614.430318369, 34811158.056031875, 309198300.3162963, 472884039.5369748]),
    (6, 1.0, 2.0, 20.0, 0.01, &[0.9459488688201096, 33.09283158858181, 654.3319089183931, 7253.91968087291, 41334.16265584854, 96756.06506757783, 76737.77906436578]),
    (6, 0.7, 3.0, 15.0, 0.01, &[0.7384716176809663, 20.72927302124298, 327.4136096583242, 2962.3034446541424, 14773.715211288874, 37462.048827278835, 46211.8022831168]),
    (6, 0.3, 10.0, 40.0, 0.01, &[1.7163330305727973, 101.312612668762, 3639.627649776224, 78270.427498344, 981438.4409736182, 7429652.835128116, 37769139.580763325]),
    (6, 2.0, 1.0, 5.0, 0.01, &[0.2831614577505888, 3.2434797135377993, 20.44073424074938, 73.99054862947963, 147.4435543779387, 135.5150441451482, 27.04760636744948]),
    (6, 0.9, 20.0, 8.0, 0.01, &[0.7202218642030792, 20.42221935276661, 337.74946424938577, 3371.2357150489493, 20026.060196034883, 65263.72727418845, 89940.37597967168]),
];

#[test]
fn exact_gains_match_the_reference_values() {
    for &(p, z, wn, pd, ts, want) in &REFERENCE_EXACT_GAINS {
        let d = design(p, (z, wn, pd));
        let got = d
            .discrete_gains(f64::from(ts), Discretization::Exact)
            .unwrap();
        assert_eq!(got.len, want.len());
        for (k, (&g, &w)) in got.as_slice().iter().zip(want).enumerate() {
            // Same to 1e-12 relative (a different summation order may move the last bits), and
            // the f32 gains the loop runs on are bit for bit the same.
            assert!(
                (g - w).abs() <= 1e-12 * w.abs(),
                "p={p} {z} {wn} {pd} T={ts} l{k}: {g:?} vs {w:?}"
            );
            assert_eq!(
                (g as f32).to_bits(),
                (w as f32).to_bits(),
                "p={p} T={ts} l{k}"
            );
        }
    }
    // Both paper designs are in the table.
    assert!(REFERENCE_EXACT_GAINS
        .iter()
        .any(|r| (r.0, r.1, r.3, r.4) == (3, 1.5, 130.0, 0.005)));
    assert!(REFERENCE_EXACT_GAINS
        .iter()
        .any(|r| (r.0, r.1, r.3, r.4) == (5, 1.0, 20.0, 0.005)));
}

/// Polynomial disturbance `F(t) = Σ a_i t^i` (degree < p) on one axis.
#[derive(Clone, Copy)]
struct PolyDisturbance {
    a: [f64; 6],
    len: usize,
}

impl PolyDisturbance {
    fn new(p: usize, seed: f64) -> Self {
        let mut a = [0.0; 6];
        let mut f = 1.0;
        for (i, v) in a.iter_mut().enumerate().take(p) {
            if i > 0 {
                f *= i as f64;
            }
            // Keeps F and its derivatives of order one over a few seconds.
            *v = seed * (if i % 2 == 0 { 1.0 } else { -0.7 }) * 0.6f64.powi(i as i32) / f;
        }
        Self { a, len: p }
    }
    /// d-th derivative at t.
    fn derivative(&self, d: usize, t: f64) -> f64 {
        let mut out = 0.0;
        for i in d..self.len {
            let mut c = self.a[i];
            for k in 0..d {
                c *= (i - k) as f64;
            }
            out += c * t.powi((i - d) as i32);
        }
        out
    }
    /// ∫_0^t F.
    fn integral(&self, t: f64) -> f64 {
        (0..self.len)
            .map(|i| self.a[i] * t.powi(i as i32 + 1) / (i + 1) as f64)
            .sum()
    }
}

/// Result of [`run_polynomial_case`].
struct CaseResult {
    /// Largest |ρ̂i − F^(i)| over the checked samples and the three axes.
    rho_error: [f64; 6],
    /// Largest |ψ̂ − ψ| (ψ unwrapped) over the checked samples.
    psi_error: f64,
    /// Largest |ξ| component over the run (sets the f32 rounding level).
    pose_max: f64,
}

/// Runs the observer against the exactly integrated plant `ξ̇ = R(ψ) U + F(t)` with constant
/// `U`, in a setting where `R(ψ(t)) U` is constant (`W = 0` and `F_ψ = 0`, or `Vx = Vy = 0`)
/// so the plant is integrated in closed form. Errors are taken over the last `check` samples.
#[allow(clippy::too_many_arguments)]
fn run_polynomial_case(
    d: &ObserverDesign,
    disc: Discretization,
    ts: f32,
    u: [f64; 3],
    psi0: f64,
    f: [PolyDisturbance; 3],
    steps: usize,
    check: usize,
) -> CaseResult {
    let mut obs = ExtendedStateObserver::new(d, ts, disc).unwrap();
    let ts = f64::from(ts);
    let (s, c) = psi0.sin_cos();
    let v = if u[2] == 0.0 {
        assert!(f[2].a.iter().all(|&a| a == 0.0), "ψ must stay constant");
        [c * u[0] - s * u[1], s * u[0] + c * u[1], 0.0]
    } else {
        assert!(u[0] == 0.0 && u[1] == 0.0);
        [0.0, 0.0, u[2]]
    };
    let xi0 = [0.2, -0.1, psi0];
    let plant =
        |t: f64| -> [f64; 3] { core::array::from_fn(|j| xi0[j] + v[j] * t + f[j].integral(t)) };
    let applied = Pose::new(u[0] as f32, u[1] as f32, u[2] as f32);
    let mut out = CaseResult {
        rho_error: [0.0; 6],
        psi_error: 0.0,
        pose_max: 0.0,
    };
    for k in 0..steps {
        let t = k as f64 * ts;
        let xi = plant(t);
        out.pose_max = xi.iter().fold(out.pose_max, |m, v| m.max(v.abs()));
        // Measured heading wrapped to (−π, π], as a tracker reports it.
        let y = Pose::new(xi[0] as f32, xi[1] as f32, wrap_angle(xi[2] as f32));
        obs.update(Some(&y), &applied);
        // After the step the estimate refers to t_(k+1).
        let t1 = t + ts;
        if k + check >= steps {
            for (i, e) in out.rho_error.iter_mut().enumerate().take(d.extended_states) {
                let rho = obs.extended_state(i);
                for (j, fj) in f.iter().enumerate() {
                    *e = e.max((f64::from(rho[j]) - fj.derivative(i, t1)).abs());
                }
            }
            let psi_true = plant(t1)[2];
            out.psi_error = out
                .psi_error
                .max((f64::from(obs.pose_estimate()[2]) - psi_true).abs());
        }
    }
    out
}

/// Test design: dominant pair at 12 rad/s, p_d = 20 rad/s, so 5 s of data suffice and the
/// fastest pole is `OMEGA`.
const TEST_DESIGN: (f64, f64, f64) = (0.8, 12.0, 20.0);
const OMEGA: f64 = 20.0;

/// The exact observer is exact on this plant, so what is left is f32 rounding: the
/// measurement and ξ̂ carry a rounding of `ε32 · |ξ|` (ε32 = 6e−8), which reaches ρ̂i
/// amplified by about `Ω^(i+1)` (the observer bandwidth). Tolerance:
/// `50 · ε32 · max|ξ| · Ω^(i+1)` (observed: 1–20 times `ε32 · |ξ| · Ω^(i+1)`). A one-sample
/// misalignment or an Euler-like model error would exceed it for ρ̂0 by an order of magnitude.
fn f32_tolerance(i: usize, pose_max: f64) -> f64 {
    50.0 * 6e-8 * pose_max * OMEGA.powi(i as i32 + 1)
}

#[test]
fn exact_observer_tracks_polynomial_disturbances() {
    for p in 1..=MAX_EXTENDED_STATES {
        let d = design(p, TEST_DESIGN);
        let f = [
            PolyDisturbance::new(p, 0.3),
            PolyDisturbance::new(p, -0.2),
            PolyDisturbance::new(p, 0.0),
        ];
        // Translation case: ψ fixed, W = 0, F_ψ = 0.
        let r = run_polynomial_case(
            &d,
            Discretization::Exact,
            0.005,
            [0.3, -0.2, 0.0],
            0.7,
            f,
            1000,
            100,
        );
        for (i, &e) in r.rho_error.iter().enumerate().take(p) {
            let tol = f32_tolerance(i, r.pose_max);
            assert!(e <= tol, "p={p} rho{i}: error {e:.3e} > {tol:.3e}");
        }
        // Rotation case: Vx = Vy = 0, W ≠ 0 and a heading disturbance; ψ crosses ±π
        // several times while the measurement stays wrapped.
        let f = [
            PolyDisturbance::new(p, 0.1),
            PolyDisturbance::new(p, 0.2),
            PolyDisturbance::new(p, 0.5),
        ];
        let r = run_polynomial_case(
            &d,
            Discretization::Exact,
            0.005,
            [0.0, 0.0, 1.5],
            3.0,
            f,
            1000,
            100,
        );
        for (i, &e) in r.rho_error.iter().enumerate().take(p) {
            let tol = f32_tolerance(i, r.pose_max);
            assert!(
                e <= tol,
                "p={p} rho{i} (rotating): error {e:.3e} > {tol:.3e}"
            );
        }
        assert!(r.pose_max > 8.0, "heading should have crossed ±π");
        let tol = 20.0 * 6e-8 * r.pose_max;
        assert!(r.psi_error < tol, "p={p}: ψ̂ off by {:.3e}", r.psi_error);
    }
}

/// Forward Euler is not exact for a time-varying disturbance: the one-step integration error
/// `∫F − T F(t_k) ≈ T²/2 F' + …` acts as a persistent input to the error dynamics and biases
/// ρ̂i by about `T · |F^(i+1)| · Ω^i` (observed 0.1–0.7 of that). Tolerance:
/// `T · max|F^(i+1)| · Ω^i` plus the f32 level. For p = 1 (constant disturbance) Euler is
/// exact up to f32 rounding; a p-th derivative is zero, so ρ̂(p−1) has the smallest bias.
#[test]
fn euler_observer_tracks_polynomial_disturbances_within_bias() {
    let ts = 0.005f32;
    for p in 1..=MAX_EXTENDED_STATES {
        let d = design(p, TEST_DESIGN);
        let f = [
            PolyDisturbance::new(p, 0.3),
            PolyDisturbance::new(p, -0.2),
            PolyDisturbance::new(p, 0.0),
        ];
        let r = run_polynomial_case(
            &d,
            Discretization::Euler,
            ts,
            [0.3, -0.2, 0.0],
            0.7,
            f,
            1000,
            100,
        );
        let t_end = 1000.0 * f64::from(ts);
        for (i, &e) in r.rho_error.iter().enumerate().take(p) {
            // Largest |F^(i+1)| over the run (polynomial: check both ends and a grid).
            let mut next = 0.0f64;
            for fj in &f {
                for k in 0..=50 {
                    next = next.max(fj.derivative(i + 1, t_end * f64::from(k) / 50.0).abs());
                }
            }
            let tol = f64::from(ts) * next * OMEGA.powi(i as i32) + f32_tolerance(i, r.pose_max);
            assert!(e <= tol, "p={p} rho{i}: error {e:.3e} > {tol:.3e}");
        }
    }
}

#[test]
fn open_loop_prediction_without_measurement() {
    let d = design(3, TEST_DESIGN);
    let mut obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap();
    let u = Pose::new(0.2, 0.1, 0.3);
    // Uninitialised + no measurement: nothing moves.
    obs.update(None, &u);
    assert!(!obs.is_initialized());
    assert_eq!(obs.pose_estimate(), Pose::zeros());
    // First measurement initialises (ρ̂ = 0) and then steps.
    let y = Pose::new(1.0, 2.0, 0.5);
    obs.update(Some(&y), &u);
    assert!(obs.is_initialized());
    // Innovation zero on the first step: ξ̂ = y + T R(ψ̂) U, ρ̂ = 0.
    let v = body_to_world(0.5, &u);
    let want = y + v * 0.005;
    assert!((obs.pose_estimate() - want).norm() < 1e-6);
    assert_eq!(obs.extended_state(0), Vector3::zeros());
    // Open loop: ξ̂ += T (R(ψ̂) U + ρ̂0) + …; with ρ̂ = 0 a pure integration of v.
    let before = obs.pose_estimate();
    let psi = before[2];
    obs.update(None, &u);
    let want = before + body_to_world(psi, &u) * 0.005;
    assert!((obs.pose_estimate() - want).norm() < 1e-6);
    // A NaN measurement is treated as missing.
    let before = obs.clone();
    let mut nan_obs = obs.clone();
    obs.update(None, &u);
    nan_obs.update(Some(&Pose::new(f32::NAN, 0.0, 0.0)), &u);
    assert_eq!(obs, nan_obs);
    assert_ne!(obs, before);
    // Reset.
    obs.reset();
    assert!(!obs.is_initialized());
    assert_eq!(obs.pose_estimate(), Pose::zeros());
}

#[test]
fn open_loop_keeps_an_exact_polynomial_estimate() {
    // After convergence on a constant + ramp disturbance (p = 2, exact), 40 samples without
    // measurement (occlusion) keep the estimate on the plant (the model is exact).
    let d = design(2, TEST_DESIGN);
    let mut obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap();
    let (f0, f1) = (0.2f64, -0.1f64);
    let xi = |t: f64| 1.0 + f0 * t + 0.5 * f1 * t * t;
    let zero = Pose::zeros();
    for k in 0..600 {
        let t = k as f64 * 0.005;
        let y = Pose::new(xi(t) as f32, 0.0, 0.0);
        obs.update(Some(&y), &zero);
    }
    for _ in 600..640 {
        obs.update(None, &zero);
    }
    let t = 640.0 * 0.005;
    assert!((f64::from(obs.pose_estimate()[0]) - xi(t)).abs() < 2e-5);
    assert!((f64::from(obs.extended_state(0)[0]) - (f0 + f1 * t)).abs() < 2e-3);
    assert!((f64::from(obs.extended_state(1)[0]) - f1).abs() < 2e-2);
    assert_eq!(obs.extended_state(2), Vector3::zeros());
}

#[test]
fn heading_innovation_is_wrapped() {
    let d = design(1, TEST_DESIGN);
    let mut obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap();
    obs.initialize(&Pose::new(0.0, 0.0, 3.1));
    // Measured −3.1 rad is 0.083 rad ahead of 3.1 rad, not 6.2 rad behind.
    obs.update(Some(&Pose::new(0.0, 0.0, -3.1)), &Pose::zeros());
    let psi = obs.pose_estimate()[2];
    assert!(psi > 3.1 && psi < 3.1 + 0.1, "ψ̂ = {psi}");
}

/// Similarity `D M D⁻¹`, `D = diag(T^j)`: the same eigenvalues, entries of order one.
fn scaled(m: &[[f64; 7]; 7], n: usize, ts: f64) -> [[f64; 7]; 7] {
    let mut out = [[0.0; 7]; 7];
    for i in 0..n {
        for j in 0..n {
            out[i][j] = m[i][j] * ts.powi(i as i32) / ts.powi(j as i32);
        }
    }
    out
}

proptest! {
    #[test]
    fn random_designs_are_schur_stable(
        p in 1usize..=MAX_EXTENDED_STATES,
        z in 0.1f64..3.0,
        wn in 0.5f64..60.0,
        pd in 2.0f64..300.0,
        ts in 0.001f64..0.02,
        euler in any::<bool>(),
    ) {
        let d = ObserverDesign::new(p, z, wn, pd).unwrap();
        let disc = if euler { Discretization::Euler } else { Discretization::Exact };
        let c = d.continuous_gains().unwrap();
        prop_assert!(c.as_slice().iter().all(|g| g.is_finite() && *g > 0.0));
        let (s, _) = requested_poles(&d);
        let n = d.extended_states + 1;
        // Euler is only stable while every |1 + s_k T| < 1, i.e. T < −2 Re s_k / |s_k|²
        // (T < 2ζ/ω_n for a complex pair, T < 2/p_d for the real poles): keep Euler runs to
        // at most 80 % of that bound (beyond it, Euler is unstable by design).
        let ts = if euler {
            let t_max = s
                .iter()
                .take(n)
                .map(|s| -2.0 * s.re / (s.re * s.re + s.im * s.im))
                .fold(f64::INFINITY, f64::min);
            ts.min(0.8 * t_max)
        } else {
            ts
        };
        let ts = f64::from(ts as f32);
        // Expected spectral radius: max |e^{s_k T}| (exact) or max |1 + s_k T| (Euler,
        // whose error transition I + T(A − L_c C) has the eigenvalues 1 + s_k T).
        let want = s
            .iter()
            .take(n)
            .map(|s| {
                if euler {
                    (s * ts + 1.0).modulus()
                } else {
                    (s * ts).exp().modulus()
                }
            })
            .fold(0.0, f64::max);
        prop_assert!(want < 1.0);
        let g = d.discrete_gains(ts, disc).unwrap();
        prop_assert!(g.as_slice().iter().all(|v| v.is_finite()));
        let obs = ExtendedStateObserver::new(&d, ts as f32, disc).unwrap();
        prop_assert_eq!(obs.gains(), g);
        let (m, size) = obs.error_transition();
        prop_assert_eq!(size, n);
        let eig = eig7(&scaled(&m, n, ts), n);
        let radius = eig.iter().take(n).map(|e| e.modulus()).fold(0.0, f64::max);
        prop_assert!(radius < 1.0, "spectral radius {radius}");
        // And it is the requested one. (Repeated poles come out split by about ε^(1/m) in
        // relative terms; the tolerance covers that.)
        prop_assert!((radius - want).abs() < 1e-2, "{radius} vs {want}");
    }
}

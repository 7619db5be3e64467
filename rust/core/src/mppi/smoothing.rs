//! Savitzky-Golay smoothing of a control sequence (Nav2's 9-point, order-2 filter),
//! with the commands already sent prepended so the first step stays continuous.

use crate::dynamics::ACTION_DIM;

const COEFFS: [f32; 9] = [-21.0, 14.0, 39.0, 54.0, 59.0, 54.0, 39.0, 14.0, -21.0];
const NORM: f32 = 231.0;
/// Commands of history the filter needs before the sequence.
pub const HISTORY: usize = 4;

/// Smooths `sequence` (`(horizon, ACTION_DIM)`) in place. `history` holds up to
/// `HISTORY` past commands, oldest first; missing ones repeat the oldest available
/// (or the sequence's first step). The tail is padded with the last step.
pub fn savitzky_golay(sequence: &mut [[f32; ACTION_DIM]], history: &[[f32; ACTION_DIM]]) {
    let horizon = sequence.len();
    if horizon == 0 {
        return;
    }
    let mut padded = Vec::with_capacity(horizon + 2 * HISTORY);
    let first_known = history.first().copied().unwrap_or(sequence[0]);
    for _ in history.len().min(HISTORY)..HISTORY {
        padded.push(first_known);
    }
    padded.extend_from_slice(&history[history.len().saturating_sub(HISTORY)..]);
    padded.extend_from_slice(sequence);
    let last = sequence[horizon - 1];
    padded.extend(std::iter::repeat_n(last, HISTORY));
    for (t, out) in sequence.iter_mut().enumerate() {
        for a in 0..ACTION_DIM {
            let acc: f32 = COEFFS
                .iter()
                .zip(&padded[t..t + COEFFS.len()])
                .map(|(c, u)| c * u[a])
                .sum();
            out[a] = acc / NORM;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preserves_quadratics_and_constants() {
        // An order-2 SG filter reproduces any quadratic exactly in the interior.
        let f = |t: f32| 0.3 * t * t - 2.0 * t + 1.0;
        let history: Vec<[f32; 2]> = (-4..0).map(|t| [f(t as f32), 5.0]).collect();
        let mut seq: Vec<[f32; 2]> = (0..20).map(|t| [f(t as f32), 5.0]).collect();
        let original = seq.clone();
        savitzky_golay(&mut seq, &history);
        for t in 0..16 {
            assert!((seq[t][0] - original[t][0]).abs() < 1e-3, "t={t}");
            assert!((seq[t][1] - 5.0).abs() < 1e-5);
        }
    }

    #[test]
    fn attenuates_alternating_noise() {
        let mut seq: Vec<[f32; 2]> = (0..30)
            .map(|t| [if t % 2 == 0 { 1.0 } else { -1.0 }, 0.0])
            .collect();
        savitzky_golay(&mut seq, &[]);
        assert!(seq[5..25].iter().all(|u| u[0].abs() < 0.2));
    }
}

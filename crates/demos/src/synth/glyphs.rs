//! Single-line cursive letter shapes from the public-domain Hershey "script simplex"
//! font (docs/demonstrations.md, "The synthetic corpus"), turned into via-point polylines.
//!
//! Hershey coordinates are characters offset from 'R', y pointing down, " R" lifting
//! the pen. Here y points up and units stay Hershey units until the layout scales them.

use crate::Letter;

/// The glyphs as the font gives them.
const J: &str = "SMSNTNTMSM RPVRRLdKfIgHfHdIaL^O\\Q[TYWV";
const K: &str = "MVOSRNSLTITGSFQGPIOMNSM[ RM[NXOVQSSRURVSVUTVQV RQVSWTZU[V[XZYY[V";
const Q: &str = "UUTSRRPRNSMTLVLXMZO[Q[SZ RVRUUSZPaOdOfPgRfScS\\U[XY[V";

fn decode(glyph: &str) -> Vec<Vec<[f64; 2]>> {
    let bytes = glyph.as_bytes();
    let mut segments = vec![Vec::new()];
    let mut i = 0;
    while i + 1 < bytes.len() {
        let (a, b) = (bytes[i], bytes[i + 1]);
        i += 2;
        if a == b' ' && b == b'R' {
            segments.push(Vec::new());
            continue;
        }
        let x = a as f64 - b'R' as f64;
        let y = b as f64 - b'R' as f64;
        segments.last_mut().expect("at least one segment").push([x, -y]);
    }
    segments
}

/// The letter as one pen-down polyline: the dot of j is dropped (the word is written
/// in one stroke), the pen lift in q is bridged, and points repeated where segments
/// meet are removed.
pub fn letter_path(letter: Letter) -> Vec<[f64; 2]> {
    let segments = decode(match letter {
        Letter::J => J,
        Letter::Q => Q,
        Letter::K => K,
    });
    let keep = match letter {
        Letter::J => &segments[1..],
        _ => &segments[..],
    };
    let mut path: Vec<[f64; 2]> = Vec::new();
    for segment in keep {
        for &p in segment {
            if path.last() != Some(&p) {
                path.push(p);
            }
        }
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letters_decode_to_known_points() {
        let j = letter_path(Letter::J);
        // j starts at (P, V) = (-2, 4) in font units, y flipped, and ends at (W, V) = (5, 4).
        assert_eq!(j[0], [-2.0, -4.0]);
        assert_eq!(*j.last().unwrap(), [5.0, -4.0]);
        assert_eq!(j.len(), 13);
        let q = letter_path(Letter::Q);
        assert_eq!(q[0], [3.0, -3.0]);
        // The bowl ends at (1, 8) and the bridged pen lift jumps to (4, 0).
        let lift = q.iter().position(|p| *p == [4.0, 0.0]).unwrap();
        assert_eq!(q[lift - 1], [1.0, -8.0]);
        let k = letter_path(Letter::K);
        assert_eq!((k[0], *k.last().unwrap()), ([-5.0, -4.0], [9.0, -4.0]));
        // k's loop and leg share end points: no repeats.
        assert!(k.windows(2).all(|w| w[0] != w[1]));
    }

    #[test]
    fn j_and_q_descend_and_k_ascends() {
        let ymin = |l| letter_path(l).iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let ymax = |l| letter_path(l).iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        // Baseline at -9: j and q go 12 below it; k rises to +12.
        assert_eq!(ymin(Letter::J), -21.0);
        assert_eq!(ymin(Letter::Q), -21.0);
        assert_eq!(ymax(Letter::K), 12.0);
    }
}

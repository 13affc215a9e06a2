//! Colours and glyphs shared by the PNG renderer and the terminal view, so a class looks the
//! same in `render`, `spectrum` and `watch`.

use terraspec_ipc::MAX_CLASSES;

/// An sRGB colour.
pub type Rgb = (u8, u8, u8);

/// One colour per class: the Okabe–Ito palette (designed to stay distinct under the common
/// colour-vision deficiencies) without its black, then Paul Tol's "muted" scheme for maps
/// with more than seven classes.
pub const CLASS_COLOURS: [Rgb; MAX_CLASSES] = [
    (0xE6, 0x9F, 0x00), // orange
    (0x56, 0xB4, 0xE9), // sky blue
    (0x00, 0x9E, 0x73), // bluish green
    (0xF0, 0xE4, 0x42), // yellow
    (0x00, 0x72, 0xB2), // blue
    (0xD5, 0x5E, 0x00), // vermillion
    (0xCC, 0x79, 0xA7), // reddish purple
    (0x33, 0x22, 0x88), // indigo
    (0x88, 0xCC, 0xEE), // cyan
    (0x44, 0xAA, 0x99), // teal
    (0x11, 0x77, 0x33), // green
    (0x99, 0x99, 0x33), // olive
    (0xDD, 0xCC, 0x77), // sand
    (0xCC, 0x66, 0x77), // rose
    (0x88, 0x22, 0x55), // wine
    (0xAA, 0x44, 0x99), // purple
];

/// Cells never observed: a neutral grey that no class colour or colour-map entry uses.
pub const UNOBSERVED: Rgb = (0x9E, 0x9E, 0x9E);

/// Observed cells without a class (the model gave none): a darker grey.
pub const NO_CLASS: Rgb = (0x5A, 0x5A, 0x5A);

/// Friction measured by wheel contacts (`render --layer measured`).
pub const MEASURED: Rgb = (0xE6, 0x9F, 0x00);
/// Model friction corrected online from contacts elsewhere.
pub const CORRECTED: Rgb = (0x00, 0x72, 0xB2);
/// Friction learned by appearance from the wheels elsewhere (the online learner).
pub const LEARNED: Rgb = (0x00, 0x9E, 0x73);
/// Model friction as the model gave it.
pub const SEEN: Rgb = (0xDD, 0xDD, 0xDD);

/// A cell of this robot's own evidence only (`render --layer source`).
pub const OWN: Rgb = (0x56, 0xB4, 0xE9);
/// A cell of other robots' evidence only (provenance `REMOTE` alone).
pub const REMOTE: Rgb = (0xD5, 0x5E, 0x00);
/// A cell of both.
pub const OWN_AND_REMOTE: Rgb = (0xCC, 0x79, 0xA7);

/// Colour of class `id`; ids past the palette wrap around rather than fail.
pub fn class_colour(id: usize) -> Rgb {
    CLASS_COLOURS[id % CLASS_COLOURS.len()]
}

/// Control points of the viridis colour map (perceptually uniform, colour-blind friendly),
/// at 0, 0.25, 0.5, 0.75 and 1.
const VIRIDIS: [Rgb; 5] =
    [(0x44, 0x01, 0x54), (0x3B, 0x52, 0x8B), (0x21, 0x91, 0x8C), (0x5E, 0xC9, 0x62), (0xFD, 0xE7, 0x25)];

/// Maps `t` in 0..=1 (clamped; NaN counts as 0) to a viridis colour.
pub fn colour_map(t: f32) -> Rgb {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let pos = t * (VIRIDIS.len() - 1) as f32;
    let i = (pos.floor() as usize).min(VIRIDIS.len() - 2);
    let f = pos - i as f32;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let mix = |x: u8, y: u8| (f32::from(x) + (f32::from(y) - f32::from(x)) * f).round() as u8;
    (mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// One distinct glyph per class: the first letter of the name not yet taken (upper case),
/// falling back to digits, so "grass" and "gravel" become `G` and `R`.
pub fn class_glyphs<S: AsRef<str>>(names: &[S]) -> Vec<char> {
    let mut taken: Vec<char> = Vec::with_capacity(names.len());
    for name in names {
        let letters = name.as_ref().chars().filter(|c| c.is_ascii_alphabetic()).map(|c| c.to_ascii_uppercase());
        let glyph = letters.chain('0'..='9').find(|c| !taken.contains(c)).unwrap_or('?');
        taken.push(glyph);
    }
    taken
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_colours_are_distinct_and_not_grey() {
        for (i, a) in CLASS_COLOURS.iter().enumerate() {
            assert_ne!(*a, UNOBSERVED);
            assert_ne!(*a, NO_CLASS);
            assert!(CLASS_COLOURS[i + 1..].iter().all(|b| b != a), "duplicate colour {a:?}");
        }
    }

    #[test]
    fn colour_map_hits_its_ends_and_clamps() {
        assert_eq!(colour_map(0.0), VIRIDIS[0]);
        assert_eq!(colour_map(1.0), VIRIDIS[4]);
        assert_eq!(colour_map(7.0), VIRIDIS[4]);
        assert_eq!(colour_map(f32::NAN), VIRIDIS[0]);
        assert_eq!(colour_map(0.5), VIRIDIS[2]);
    }

    #[test]
    fn glyphs_are_unique_even_when_names_share_a_first_letter() {
        assert_eq!(class_glyphs(&["grass", "gravel", "asphalt", "gg"]), vec!['G', 'R', 'A', '0']);
    }
}

//! A 5x7 bitmap font embedded in code, so labels render the same on every machine without a
//! system font. It holds the glyphs the project draws: digits, "A" (the chosen direction) and a
//! few letters; other characters are an error, not a silent blank.

/// Glyph width and height in font pixels (before scaling).
pub const GLYPH_WIDTH: u32 = 5;
pub const GLYPH_HEIGHT: u32 = 7;
/// Horizontal gap between glyphs, in font pixels.
pub const GLYPH_SPACING: u32 = 1;

/// The rows of a glyph, top to bottom; bit 4 is the leftmost pixel.
pub fn glyph(c: char) -> Option<[u8; 7]> {
    let rows: [&str; 7] = match c {
        '0' => [".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###."],
        '1' => ["..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###."],
        '2' => [".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####"],
        '3' => ["#####", "...#.", "..#..", "...#.", "....#", "#...#", ".###."],
        '4' => ["...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#."],
        '5' => ["#####", "#....", "####.", "....#", "....#", "#...#", ".###."],
        '6' => ["..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###."],
        '7' => ["#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#..."],
        '8' => [".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###."],
        '9' => [".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##.."],
        'A' => [".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"],
        'R' => ["####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#"],
        'G' => [".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".####"],
        'C' => [".###.", "#...#", "#....", "#....", "#....", "#...#", ".###."],
        '-' => [".....", ".....", ".....", "#####", ".....", ".....", "....."],
        '?' => [".###.", "#...#", "....#", "...#.", "..#..", ".....", "..#.."],
        ' ' => [".....", ".....", ".....", ".....", ".....", ".....", "....."],
        _ => return None,
    };
    let mut out = [0u8; 7];
    for (o, row) in out.iter_mut().zip(rows) {
        *o = row.bytes().fold(0u8, |acc, b| (acc << 1) | (b == b'#') as u8);
    }
    Some(out)
}

/// Whether every character of `text` has a glyph.
pub fn can_render(text: &str) -> bool {
    text.chars().all(|c| glyph(c).is_some())
}

/// Size in pixels of `text` drawn at integer `scale`.
pub fn text_size(text: &str, scale: u32) -> (u32, u32) {
    let n = text.chars().count() as u32;
    let w = if n == 0 { 0 } else { n * GLYPH_WIDTH + (n - 1) * GLYPH_SPACING };
    (w * scale, GLYPH_HEIGHT * scale)
}

/// Calls `set(x, y)` for every lit pixel of `text` drawn at `scale` with its top-left corner at
/// (`x0`, `y0`). Characters without a glyph are skipped (check with [`can_render`] first).
pub fn for_each_pixel(text: &str, x0: i64, y0: i64, scale: u32, mut set: impl FnMut(i64, i64)) {
    let s = scale as i64;
    for (i, c) in text.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        let gx = x0 + i as i64 * (GLYPH_WIDTH + GLYPH_SPACING) as i64 * s;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..GLYPH_WIDTH as i64 {
                if bits & (1 << (GLYPH_WIDTH as i64 - 1 - col)) != 0 {
                    for dy in 0..s {
                        for dx in 0..s {
                            set(gx + col * s + dx, y0 + r as i64 * s + dy);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_label_the_project_draws_has_a_glyph() {
        for n in 0..=99 {
            assert!(can_render(&n.to_string()), "{n}");
        }
        assert!(can_render("A") && can_render("R") && !can_render("é"));
        // Glyphs are distinct: no two digits share a bitmap.
        let digits: Vec<_> = ('0'..='9').map(|c| glyph(c).unwrap()).collect();
        for i in 0..10 {
            for j in i + 1..10 {
                assert_ne!(digits[i], digits[j], "{i} vs {j}");
            }
        }
        assert_eq!(text_size("12", 2), (22, 14));
        let mut lit = 0;
        for_each_pixel("1", 0, 0, 1, |_, _| lit += 1);
        assert_eq!(lit, 10);
    }
}

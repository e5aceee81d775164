//! ALE's NTSC palette and the screen path built on it: ALE's palette-indexed
//! screen (`getScreen`, one byte per pixel) turned into the grey frame that baselines'
//! MaxAndSkip + WarpFrame compute from two RGB screens, in one table lookup per pixel.
//!
//! `getScreenRGB` expands every index through this palette (`ColourPalette::applyPaletteRGB`,
//! ALE 0.6 `standard` palette, the one Gym's NTSC ROMs use); MaxAndSkip then takes the
//! channel-wise maximum of the last two RGB screens and WarpFrame greys it with OpenCV's
//! weights ([`gray_pixel`]). Both steps depend only on the two indices of a pixel, so
//! [`PairGrey`] tabulates grey(max(rgb(a), rgb(b))) for all 256 × 256 pairs once: the same
//! bytes as the RGB path (the ale-py equivalence test runs on this path), without the two
//! 100 KB RGB screens.

use super::preprocess::gray_pixel;

/// ALE 0.6's `NTSCPalette` (`src/common/Palettes.hpp`): index → 0xRRGGBB. Even indices are the
/// console's colours; each odd one repeats its even neighbour's luminance as grey (what
/// `getScreenGrayscale` reads), and `getScreenRGB` expands any index through this table.
pub const NTSC_PALETTE: [u32; 256] = [
    0x000000, 0x000000, 0x4a4a4a, 0x4a4a4a, 0x6f6f6f, 0x6f6f6f, 0x8e8e8e, 0x8e8e8e, 0xaaaaaa,
    0xaaaaaa, 0xc0c0c0, 0xc0c0c0, 0xd6d6d6, 0xd6d6d6, 0xececec, 0xececec, 0x484800, 0x404040,
    0x69690f, 0x5f5f5f, 0x86861d, 0x7a7a7a, 0xa2a22a, 0x949494, 0xbbbb35, 0xacacac, 0xd2d240,
    0xc1c1c1, 0xe8e84a, 0xd6d6d6, 0xfcfc54, 0xe9e9e9, 0x7c2c00, 0x3f3f3f, 0x904811, 0x575757,
    0xa26221, 0x6e6e6e, 0xb47a30, 0x838383, 0xc3903d, 0x969696, 0xd2a44a, 0xa7a7a7, 0xdfb755,
    0xb8b8b8, 0xecc860, 0xc7c7c7, 0x901c00, 0x3b3b3b, 0xa33915, 0x555555, 0xb55328, 0x6b6b6b,
    0xc66c3a, 0x818181, 0xd5824a, 0x949494, 0xe39759, 0xa7a7a7, 0xf0aa67, 0xb7b7b7, 0xfcbc74,
    0xc7c7c7, 0x940000, 0x2c2c2c, 0xa71a1a, 0x444444, 0xb83232, 0x5a5a5a, 0xc84848, 0x6e6e6e,
    0xd65c5c, 0x808080, 0xe46f6f, 0x929292, 0xf08080, 0xa1a1a1, 0xfc9090, 0xb0b0b0, 0x840064,
    0x333333, 0x97197a, 0x4a4a4a, 0xa8308f, 0x5f5f5f, 0xb846a2, 0x737373, 0xc659b3, 0x848484,
    0xd46cc3, 0x959595, 0xe07cd2, 0xa4a4a4, 0xec8ce0, 0xb2b2b2, 0x500084, 0x272727, 0x68199a,
    0x3f3f3f, 0x7d30ad, 0x555555, 0x9246c0, 0x6b6b6b, 0xa459d0, 0x7d7d7d, 0xb56ce0, 0x8f8f8f,
    0xc57cee, 0x9f9f9f, 0xd48cfc, 0xaeaeae, 0x140090, 0x161616, 0x331aa3, 0x313131, 0x4e32b5,
    0x494949, 0x6848c6, 0x606060, 0x7f5cd5, 0x747474, 0x956fe3, 0x888888, 0xa980f0, 0x999999,
    0xbc90fc, 0xa9a9a9, 0x000094, 0x111111, 0x181aa7, 0x292929, 0x2d32b8, 0x404040, 0x4248c8,
    0x555555, 0x545cd6, 0x686868, 0x656fe4, 0x797979, 0x7580f0, 0x898989, 0x8490fc, 0x999999,
    0x001c88, 0x202020, 0x183b9d, 0x3c3c3c, 0x2d57b0, 0x555555, 0x4272c2, 0x6d6d6d, 0x548ad2,
    0x828282, 0x65a0e1, 0x969696, 0x75b5ef, 0xa8a8a8, 0x84c8fc, 0xbababa, 0x003064, 0x282828,
    0x185080, 0x454545, 0x2d6d98, 0x5f5f5f, 0x4288b0, 0x787878, 0x54a0c5, 0x8d8d8d, 0x65b7d9,
    0xa2a2a2, 0x75cceb, 0xb6b6b6, 0x84e0fc, 0xc8c8c8, 0x004030, 0x2b2b2b, 0x18624e, 0x4a4a4a,
    0x2d8169, 0x656565, 0x429e82, 0x7f7f7f, 0x54b899, 0x979797, 0x65d1ae, 0xadadad, 0x75e7c2,
    0xc1c1c1, 0x84fcd4, 0xd4d4d4, 0x004400, 0x282828, 0x1a661a, 0x474747, 0x328432, 0x626262,
    0x48a048, 0x7c7c7c, 0x5cba5c, 0x939393, 0x6fd26f, 0xa9a9a9, 0x80e880, 0xbdbdbd, 0x90fc90,
    0xcfcfcf, 0x143c00, 0x292929, 0x355f18, 0x4a4a4a, 0x527e2d, 0x686868, 0x6e9c42, 0x848484,
    0x87b754, 0x9d9d9d, 0x9ed065, 0xb5b5b5, 0xb4e775, 0xcbcbcb, 0xc8fc84, 0xdfdfdf, 0x303800,
    0x2f2f2f, 0x505916, 0x4f4f4f, 0x6d762b, 0x6b6b6b, 0x88923e, 0x858585, 0xa0ab4f, 0x9d9d9d,
    0xb7c25f, 0xb3b3b3, 0xccd86e, 0xc8c8c8, 0xe0ec7c, 0xdcdcdc, 0x482c00, 0x2f2f2f, 0x694d14,
    0x4f4f4f, 0x866a26, 0x6b6b6b, 0xa28638, 0x858585, 0xbb9f47, 0x9d9d9d, 0xd2b656, 0xb3b3b3,
    0xe8cc63, 0xc8c8c8, 0xfce070, 0xdcdcdc,
];

/// RGB bytes of a palette index, as `getScreenRGB` writes them.
#[inline]
pub fn rgb(index: u8) -> [u8; 3] {
    let c = NTSC_PALETTE[index as usize];
    [(c >> 16) as u8, (c >> 8) as u8, c as u8]
}

/// grey(max(rgb(a), rgb(b))) for every pair of palette indices.
pub struct PairGrey {
    table: Vec<u8>,
}

impl Default for PairGrey {
    fn default() -> Self {
        let mut table = vec![0u8; 256 * 256];
        for a in 0..256usize {
            let ca = rgb(a as u8);
            for b in 0..256usize {
                let cb = rgb(b as u8);
                table[a * 256 + b] =
                    gray_pixel(ca[0].max(cb[0]), ca[1].max(cb[1]), ca[2].max(cb[2]));
            }
        }
        PairGrey { table }
    }
}

impl PairGrey {
    /// The grey screen of two max-pooled palette screens (210×160 each).
    pub fn pooled_grey(&self, a: &[u8], b: &[u8], out: &mut [u8]) {
        assert!(a.len() == out.len() && b.len() == out.len());
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o = self.table[(x as usize) << 8 | y as usize];
        }
    }
}

/// The RGB screen (H×W×3) of two max-pooled palette screens, as the RGB path pools it.
pub fn pooled_rgb(a: &[u8], b: &[u8], out: &mut [u8]) {
    assert!(a.len() == b.len() && out.len() == 3 * a.len());
    for ((o, &x), &y) in out.chunks_exact_mut(3).zip(a).zip(b) {
        let (cx, cy) = (rgb(x), rgb(y));
        o[0] = cx[0].max(cy[0]);
        o[1] = cx[1].max(cy[1]);
        o[2] = cx[2].max(cy[2]);
    }
}

/// Palette indices of an RGB screen whose pixels are palette colours (an older snapshot's
/// MaxAndSkip buffer): the lowest index of each colour, which has the same RGB, so the grey
/// frames computed from it are the same.
pub fn indices_of(rgb_screen: &[u8], out: &mut [u8]) -> Result<(), String> {
    assert_eq!(rgb_screen.len(), 3 * out.len());
    let mut lookup = std::collections::HashMap::new();
    for i in (0..=255u8).rev() {
        lookup.insert(rgb(i), i);
    }
    for (o, px) in out.iter_mut().zip(rgb_screen.chunks_exact(3)) {
        *o = *lookup
            .get(&[px[0], px[1], px[2]])
            .ok_or_else(|| format!("colour {px:?} is not in ALE's NTSC palette"))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_table_is_grey_of_the_channel_maximum() {
        let t = PairGrey::default();
        let (a, b) = ([0u8, 0x0e, 0x44, 0x92], [0x0e, 0u8, 0x92, 0x44]);
        let mut out = [0u8; 4];
        t.pooled_grey(&a, &b, &mut out);
        let mut rgb_out = [0u8; 12];
        pooled_rgb(&a, &b, &mut rgb_out);
        for i in 0..4 {
            let p = &rgb_out[3 * i..3 * i + 3];
            assert_eq!(out[i], gray_pixel(p[0], p[1], p[2]));
        }
        // Black and white (0x0e is ALE's brightest grey 0xececec).
        assert_eq!(rgb(0x0e), [0xec, 0xec, 0xec]);
        assert_eq!(out[0], out[1]);
    }
}

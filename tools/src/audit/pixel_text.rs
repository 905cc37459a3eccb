//! A bitmap [`DrawingBackend`] for PNG plots whose text needs no font file: everything is drawn by
//! plotters' `BitMapBackend`, except text, which is drawn from the public-domain 8×8 glyphs of
//! `font8x8` scaled by whole pixels. A TrueType stack (font-kit/ab_glyph plus a font embedded
//! or found on the system) would cost compile time and a runtime dependency for axis labels.

use font8x8::legacy::BASIC_LEGACY;
use plotters::prelude::BitMapBackend;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
};

/// Glyph cell [px] at scale 1.
const GLYPH_PX: i32 = 8;

/// Whole-pixel scale for a font of `size` px: 8 px glyphs at 1×, 16 px at 2×, ….
fn scale_for(size: f64) -> i32 {
    ((size / 9.0).round() as i32).max(1)
}

/// The glyph of `c` (printable ASCII; everything else is drawn as '?').
fn glyph(c: char) -> &'static [u8; 8] {
    let code = c as usize;
    if (0x20..0x7F).contains(&code) {
        &BASIC_LEGACY[code]
    } else {
        &BASIC_LEGACY['?' as usize]
    }
}

/// `BitMapBackend` with [`font8x8`] text.
pub struct PixelTextBackend<'a> {
    inner: BitMapBackend<'a>,
}

impl<'a> PixelTextBackend<'a> {
    /// Draws into `buffer` (RGB, `width × height × 3` bytes).
    pub fn with_buffer(buffer: &'a mut [u8], size: (u32, u32)) -> Self {
        Self {
            inner: BitMapBackend::with_buffer(buffer, size),
        }
    }
}

impl DrawingBackend for PixelTextBackend<'_> {
    type ErrorType = <BitMapBackend<'static> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.present()
    }
    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_pixel(point, color)
    }
    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_line(from, to, style)
    }
    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }
    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_path(path, style)
    }
    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_circle(center, radius, style, fill)
    }
    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.fill_polygon(vert, style)
    }
    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<TStyle: BackendTextStyle>(
        &self,
        text: &str,
        style: &TStyle,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let px = (GLYPH_PX * scale_for(style.size())) as u32;
        Ok((px * text.chars().count() as u32, px))
    }

    fn draw_text<TStyle: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &TStyle,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let scale = scale_for(style.size());
        let cell = GLYPH_PX * scale;
        let (width, height) = (cell * text.chars().count() as i32, cell);
        // Anchor offsets in the unrotated text frame, then rotate about `pos` as plotters does.
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Center => -width / 2,
            HPos::Right => -width,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let transform = style.transform();
        for (i, c) in text.chars().enumerate() {
            for (row, bits) in glyph(c).iter().enumerate() {
                for col in 0..GLYPH_PX {
                    if bits & (1 << col) == 0 {
                        continue;
                    }
                    for sy in 0..scale {
                        for sx in 0..scale {
                            let x = dx + i as i32 * cell + col * scale + sx;
                            let y = dy + row as i32 * scale + sy;
                            let (rx, ry) = transform.transform(x, y);
                            self.inner.draw_pixel((pos.0 + rx, pos.1 + ry), color)?;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;

    fn dark_pixels(buf: &[u8]) -> usize {
        buf.chunks(3).filter(|p| p[0] < 128).count()
    }

    #[test]
    fn text_is_drawn_and_scaled() {
        let (w, h) = (200u32, 60u32);
        let mut small = vec![255u8; (w * h * 3) as usize];
        let mut large = small.clone();
        for (buf, size) in [(&mut small, 9.0), (&mut large, 18.0)] {
            let root = PixelTextBackend::with_buffer(buf, (w, h)).into_drawing_area();
            root.draw_text(
                "Ab",
                &("sans-serif", size).into_font().color(&BLACK),
                (2, 2),
            )
            .unwrap();
            root.present().unwrap();
        }
        let ink = dark_pixels(&small);
        assert!(ink > 10, "glyph pixels drawn: {ink}");
        assert_eq!(
            dark_pixels(&large),
            4 * ink,
            "2× scale covers 4× the pixels"
        );
    }

    #[test]
    fn unprintable_characters_fall_back_to_a_glyph() {
        assert_eq!(glyph('µ'), glyph('?'));
        assert_ne!(glyph('A'), glyph('?'));
    }
}

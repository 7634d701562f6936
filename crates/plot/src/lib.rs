//! PNG charts of training curves and drawing primitives for visual overlays, with an embedded
//! 5x7 bitmap font (no font files).
//!
//! - [`line_chart`]: axes with nice-number ticks and labels, grid, legend, title, optional
//!   log10 y axis; [`ChartLayout`] gives its data-to-pixel mapping. [`charts_grid`] tiles
//!   charts into one image.
//! - [`draw_line`], [`fill_rect`], [`draw_rect`], [`draw_text`] / [`text_size`]: clipped
//!   primitives on any [`image::RgbImage`].
//! - [`save_png_atomic`]: write to a temporary file in the same folder, then rename.
mod chart;
mod draw;
pub mod font;
mod save;

pub use chart::{charts_grid, format_tick, line_chart, Axis, ChartLayout, Series};
pub use draw::{draw_line, draw_rect, draw_text, fill_rect, text_size};
pub use save::{save_png_atomic, PlotError};

//! Figures and tables for papers: plots (PNG and SVG) of training curves, and later the
//! paper's Figs. 3–6 and the Markdown/HTML report.

pub mod plot;

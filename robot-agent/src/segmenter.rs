//! Per-pixel semantic segmentation behind the [`Segmenter`] interface (method.md 1).
//!
//! The paper used a ResNet FCN trained on ADE20K. [`ColourIndexSegmenter`] needs no weights: the
//! normalised excess-green index `(2g - r - b) / (r + g + b)` finds vegetation, and a blue-dominance
//! index on dark pixels finds water. A learned model replaces it by implementing [`Segmenter`].

use hardware::RgbdFrame;
use serde::{Deserialize, Serialize};
use terrain::semantics::Label;

/// Labels every pixel of a frame.
pub trait Segmenter: Send {
    /// Writes one label per pixel, row-major, into `labels` (resized to the frame).
    fn segment(&mut self, frame: &RgbdFrame, labels: &mut Vec<Label>);
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColourIndexConfig {
    /// Vegetation where `(2g - r - b) / (r + g + b)` exceeds this.
    pub excess_green_min: f32,
    /// ... and the green channel is at least this bright (in near-black pixels the hue is noise;
    /// a shaded canopy edge is dark but still green).
    pub green_min: u8,
    /// Water where `b - max(r, g)` exceeds this ...
    pub blue_dominance_min: i32,
    /// ... and `r + g + b` is below this (open water is dark).
    pub water_brightness_max: u32,
}

impl Default for ColourIndexConfig {
    fn default() -> Self {
        Self {
            excess_green_min: 0.3,
            green_min: 20,
            blue_dominance_min: 15,
            water_brightness_max: 260,
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct ColourIndexSegmenter {
    config: ColourIndexConfig,
}

impl ColourIndexSegmenter {
    pub fn new(config: ColourIndexConfig) -> Self {
        Self { config }
    }

    pub fn label(&self, [r, g, b]: [u8; 3]) -> Label {
        let (ri, gi, bi) = (r as i32, g as i32, b as i32);
        let sum = (ri + gi + bi).max(1);
        let exg = (2 * gi - ri - bi) as f32 / sum as f32;
        if exg > self.config.excess_green_min && g >= self.config.green_min {
            return Label::Plants;
        }
        if bi - ri.max(gi) > self.config.blue_dominance_min
            && (sum as u32) < self.config.water_brightness_max
        {
            return Label::Water;
        }
        Label::Other
    }
}

impl Segmenter for ColourIndexSegmenter {
    fn segment(&mut self, frame: &RgbdFrame, labels: &mut Vec<Label>) {
        labels.clear();
        labels.extend(frame.rgb.iter().map(|&c| self.label(c)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn surfaces_of_the_simulator_are_told_apart_under_noise() {
        let s = ColourIndexSegmenter::default();
        // The simulator's default colours (sim::scenario::Surface::default_color), +-2 sigma of its
        // colour noise (8 per channel) in the worst direction for each decision.
        assert_eq!(s.label([62, 138, 48]), Label::Plants);
        assert_eq!(s.label([78, 122, 64]), Label::Plants);
        assert_eq!(s.label([22, 42, 92]), Label::Water);
        assert_eq!(s.label([38, 58, 76]), Label::Water);
        for other in [
            [122, 88, 58],
            [106, 104, 42],
            [118, 116, 112],
            [165, 165, 168],
            [102, 100, 128],
        ] {
            assert_eq!(s.label(other), Label::Other, "{other:?}");
        }
        assert_eq!(s.label([0, 0, 0]), Label::Other);
    }
}

//! `train/loss.svg`: the loss curve, self-contained SVG (no plotting dependency), log-scaled loss
//! against the step, redrawn at every save.

use super::StepLog;

const W: f64 = 640.0;
const H: f64 = 360.0;
const PAD: f64 = 48.0;

pub fn loss_svg(log: &[StepLog]) -> String {
    let points: Vec<(f64, f64)> =
        log.iter().filter(|l| l.loss > 0.0 && l.loss.is_finite()).map(|l| (l.step as f64, l.loss.log10())).collect();
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    if points.is_empty() {
        svg.push_str("<text x=\"20\" y=\"30\">no steps logged yet</text>\n</svg>\n");
        return svg;
    }
    let (x0, x1) = (points[0].0, points.last().map_or(1.0, |p| p.0).max(points[0].0 + 1.0));
    let (mut y0, mut y1) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    if y1 - y0 < 1e-9 {
        y0 -= 0.5;
        y1 += 0.5;
    }
    let px = |x: f64| PAD + (x - x0) / (x1 - x0) * (W - 2.0 * PAD);
    let py = |y: f64| H - PAD - (y - y0) / (y1 - y0) * (H - 2.0 * PAD);
    let path: Vec<String> = points.iter().map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y))).collect();
    svg.push_str(&format!(
        "<line x1=\"{PAD}\" y1=\"{b}\" x2=\"{r}\" y2=\"{b}\" stroke=\"black\"/>\n<line x1=\"{PAD}\" y1=\"{PAD}\" x2=\"{PAD}\" y2=\"{b}\" stroke=\"black\"/>\n\
         <polyline fill=\"none\" stroke=\"#1f77b4\" stroke-width=\"1.5\" points=\"{}\"/>\n\
         <text x=\"{PAD}\" y=\"{t}\">loss (log scale): {:.4} at step {} .. {:.4} at step {}</text>\n\
         <text x=\"{PAD}\" y=\"{lbl}\">step {x0} .. {x1}</text>\n\
         <text x=\"4\" y=\"{PAD}\">{:.3e}</text>\n<text x=\"4\" y=\"{b}\">{:.3e}</text>\n</svg>\n",
        path.join(" "),
        10f64.powf(points[0].1),
        points[0].0,
        10f64.powf(points[points.len() - 1].1),
        points[points.len() - 1].0,
        10f64.powf(y1),
        10f64.powf(y0),
        b = H - PAD,
        r = W - PAD,
        t = PAD - 16.0,
        lbl = H - 16.0,
    ));
    svg
}

#include "xray/ingest.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "layer/error.h"
#include "xray/registration.h"

namespace spreadlab::xray {

namespace {

// Sums a stack into `sum` (resized); a pixel that reaches adc_max in any frame becomes NaN.
void SumStack(FrameStack& stack, double adc_max, std::vector<double>& sum) {
  const std::size_t n = static_cast<std::size_t>(stack.nx()) * stack.ny();
  sum.assign(n, 0.0);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const auto max_value = static_cast<std::uint16_t>(std::min(adc_max, 65535.0));
  for (int f = 0; f < stack.frames(); ++f) {
    const std::uint16_t* p = stack.Read(f);
    double* s = sum.data();
#pragma omp parallel for schedule(static)
    for (std::size_t i = 0; i < n; ++i) s[i] = p[i] >= max_value ? nan : s[i] + p[i];
  }
}

// An image the dark is subtracted from, with the weight of each dark frame.
struct DarkTarget {
  double* data;
  double weight;
};

// Subtracts every frame of a dark stack, weighted, from each target (NaN where a dark frame
// saturates). If `diff` is given, the difference of the first two frames on every 4th row and
// column is appended to it (for the read-noise estimate).
void SubtractDark(FrameStack& stack, double adc_max, const std::vector<DarkTarget>& targets,
                  std::vector<double>* diff) {
  const std::size_t n = static_cast<std::size_t>(stack.nx()) * stack.ny();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const auto max_value = static_cast<std::uint16_t>(std::min(adc_max, 65535.0));
  std::vector<std::uint16_t> first_sub;
  for (int f = 0; f < stack.frames(); ++f) {
    const std::uint16_t* p = stack.Read(f);
    for (const DarkTarget& t : targets) {
      double* img = t.data;
      const double w = t.weight;
#pragma omp parallel for schedule(static)
      for (std::size_t i = 0; i < n; ++i) img[i] = p[i] >= max_value ? nan : img[i] - w * p[i];
    }
    if (diff && f < 2) {
      // Every 4th pixel each way is plenty on a detector image; small images use them all.
      const int step = stack.nx() >= 64 && stack.ny() >= 64 ? 4 : 1;
      std::size_t k = 0;
      for (int y = 0; y < stack.ny(); y += step) {
        for (int x = 0; x < stack.nx(); x += step, ++k) {
          const std::uint16_t v = p[static_cast<std::size_t>(y) * stack.nx() + x];
          if (f == 0) {
            first_sub.push_back(v);
          } else if (v < max_value && first_sub[k] < max_value) {
            diff->push_back(static_cast<double>(v) - first_sub[k]);
          }
        }
      }
    }
  }
}

double Median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

void CheckSameShape(const FrameStack& a, const FrameStack& b) {
  if (a.nx() != b.nx() || a.ny() != b.ny()) {
    throw InputError(b.what() + " are " + std::to_string(b.nx()) + "×" + std::to_string(b.ny()) +
                     " but " + a.what() + " are " + std::to_string(a.nx()) + "×" +
                     std::to_string(a.ny()) + " (all roles must have one frame size)");
  }
}

}  // namespace

CountImages Ingest(const IngestOptions& o, IngestReport* report) {
  auto dark_b = FrameStack::Open(o.dark_before, "dark_before", o.roi);
  auto bare = FrameStack::Open(o.bare, "bare", o.roi);
  auto layer = FrameStack::Open(o.layer, "layer", o.roi);
  std::unique_ptr<FrameStack> dark_a, flat;
  if (o.dark_after) dark_a = FrameStack::Open(*o.dark_after, "dark_after", o.roi);
  if (o.register_layer && !o.flat) {
    throw InputError(
        "registration (--register) needs open-beam flat frames (--flat, or a 'flat' "
        "dataset): the detector's gain pattern stays with the pixels while the plate "
        "moves, so each image must be gain-corrected before it is shifted");
  }
  if (o.flat) flat = FrameStack::Open(*o.flat, "flat", o.roi);
  CheckSameShape(*bare, *layer);
  CheckSameShape(*bare, *dark_b);
  if (dark_a) CheckSameShape(*bare, *dark_a);
  if (flat) CheckSameShape(*bare, *flat);

  IngestReport rep;
  // Dark interpolation weights: dark(t) = (1 − a(t))·D_before + a(t)·D_after.
  double a_bare = 0.0, a_layer = 0.0, a_flat = 0.0;
  if (dark_a) {
    std::vector<const FrameStack*> timed = {dark_b.get(), dark_a.get(), bare.get(), layer.get()};
    if (flat) timed.push_back(flat.get());
    for (const FrameStack* s : timed) {
      if (!s->time_s()) {
        throw InputError(s->what() +
                         ": no acquisition time (time_s attribute, or pass it with "
                         "the --*-time-s option) — needed to interpolate the dark");
      }
    }
    const double tb = *dark_b->time_s(), ta = *dark_a->time_s();
    if (!(ta > tb)) {
      throw InputError(dark_a->what() + ": its time (" + std::to_string(ta) +
                       " s) must be after the first dark's (" + std::to_string(tb) + " s)");
    }
    a_bare = (*bare->time_s() - tb) / (ta - tb);
    a_layer = (*layer->time_s() - tb) / (ta - tb);
    if (flat) a_flat = (*flat->time_s() - tb) / (ta - tb);
    rep.dark_interpolated = true;
    rep.dark_before_time_s = tb;
    rep.dark_after_time_s = ta;
    rep.bare_time_s = *bare->time_s();
    rep.layer_time_s = *layer->time_s();
  }

  std::optional<double> gain = o.gain_adc_per_photon;
  if (!gain) gain = bare->gain_adc_per_photon();
  if (!gain) {
    throw InputError(bare->what() +
                     ": the gain (ADC per absorbed photon) is unknown; give "
                     "--gain-adc-per-photon or the root attribute gain_adc_per_photon");
  }
  if (!(*gain > 0)) throw InputError("gain_adc_per_photon must be > 0");

  CountImages im;
  im.nx = bare->nx();
  im.ny = bare->ny();
  im.n_bare = bare->frames();
  im.n_layer = layer->frames();
  im.n_dark = dark_b->frames() + (dark_a ? dark_a->frames() : 0);
  im.gain_adc_per_photon = *gain;
  const std::size_t n = static_cast<std::size_t>(im.nx) * im.ny;

  // Bare and layer are summed; then every dark frame is subtracted from both with its
  // interpolation weight, so that no dark image is ever held: two double images and one frame.
  std::vector<double> diff;
  SumStack(*bare, o.adc_max, im.bare);
  bare.reset();  // each stack is closed once read: one frame buffer at a time
  SumStack(*layer, o.adc_max, im.layer);
  layer.reset();
  std::vector<double> flat_sum;
  int n_flat = 0;
  if (flat) {
    n_flat = flat->frames();
    SumStack(*flat, o.adc_max, flat_sum);
    flat.reset();
  }
  const double nbare = im.n_bare, nlayer = im.n_layer;
  const int n_before = dark_b->frames();
  const int n_after = dark_a ? dark_a->frames() : 0;
  auto targets = [&](double share_b, double share_l, double share_f, int n_dark) {
    std::vector<DarkTarget> t = {{im.bare.data(), nbare * share_b / n_dark},
                                 {im.layer.data(), nlayer * share_l / n_dark}};
    if (!flat_sum.empty()) t.push_back({flat_sum.data(), n_flat * share_f / n_dark});
    return t;
  };
  const bool estimate_noise = !o.read_noise_adc;
  std::vector<double> diff_after;
  SubtractDark(*dark_b, o.adc_max, targets(1.0 - a_bare, 1.0 - a_layer, 1.0 - a_flat, n_before),
               estimate_noise && n_before >= 2 ? &diff : nullptr);
  dark_b.reset();
  if (dark_a) {
    SubtractDark(*dark_a, o.adc_max, targets(a_bare, a_layer, a_flat, n_after),
                 estimate_noise && n_after >= 2 ? &diff_after : nullptr);
    dark_a.reset();
  }
  // Noise of the dark estimate (units of σ_r²): dark(t) = (1 − a)·mean(D_b) + a·mean(D_a),
  // subtracted n times from each sum; bare and layer share it, hence the covariance.
  const double inv_b = 1.0 / n_before, inv_a = n_after > 0 ? 1.0 / n_after : 0.0;
  im.dark_var_bare =
      nbare * nbare * ((1 - a_bare) * (1 - a_bare) * inv_b + a_bare * a_bare * inv_a);
  im.dark_var_layer =
      nlayer * nlayer * ((1 - a_layer) * (1 - a_layer) * inv_b + a_layer * a_layer * inv_a);
  im.dark_cov = nbare * nlayer * ((1 - a_bare) * (1 - a_layer) * inv_b + a_bare * a_layer * inv_a);

  if (o.read_noise_adc) {
    im.read_noise_adc = *o.read_noise_adc;
  } else {
    diff.insert(diff.end(), diff_after.begin(), diff_after.end());
    if (diff.size() < 16) {
      throw InputError("cannot estimate the read noise: it needs two frames in a dark stack (" +
                       std::to_string(n_before) + " before, " + std::to_string(n_after) +
                       " after); give --read-noise-adc");
    }
    // Robust σ of the difference of two frames is √2 · read noise.
    const double med = Median(diff);
    for (double& v : diff) v = std::abs(v - med);
    im.read_noise_adc = 1.4826 * Median(diff) / std::sqrt(2.0);
  }

  // Dead threshold from the median bare signal per frame (on a subsample).
  std::vector<double> sub;
  sub.reserve(n / 16 + 1);
  for (std::size_t i = 0; i < n; i += 16) {
    if (std::isfinite(im.bare[i])) sub.push_back(im.bare[i] / nbare);
  }
  rep.median_bare_adc = Median(sub);
  im.dead_threshold_adc = o.dead_fraction * std::max(0.0, rep.median_bare_adc);
  if (o.register_layer) {
    const Registration reg = RegisterLayerToBare(im, flat_sum);
    rep.registered = true;
    rep.shift_x_px = reg.shift_x_px;
    rep.shift_y_px = reg.shift_y_px;
    rep.registration_response = reg.response;
  }
  if (report) *report = rep;
  return im;
}

}  // namespace spreadlab::xray

#pragma once
// Beam-path calibration from reference foils: the uncertain parameters of the X-ray path
// (plate thickness, tube voltage, detector escape fraction, …; xray::BeamParameter) fitted with
// Ceres so that the forward model reproduces the measured transmissions of foils of known
// thickness.
//
// The model of foil i: T_i = T(path(p), foil material, t_i) with its thickness t_i a nuisance
// parameter of prior N(nominal_i, tolerance_i²) (foils are only as thick as their tolerance
// says). Each fitted parameter has a weak prior N(start value, prior σ²) so that a direction
// the foils cannot see stays at its start value instead of wandering; whether the data or the
// prior determine a parameter is reported (posterior σ below half the prior σ: determined by
// the foils). A foil image taken at another tube setting shares the fitted voltage's offset
// from the start value (actual kV = setting + (kV − start kV)).
//
// Identifiability. The singular values of the foils' Jacobian (columns scaled by the priors'
// σ, so that a value below 1 means the foils know that combination less well than its prior)
// are reported; four foils of one material at one voltage leave it close to rank one —
// plate, voltage and escape fraction all harden the beam alike — and the fit warns. What the
// foils do pin down is the path's T(d) for their material, so depths measured through the
// fitted path are right even where its parameters are not separately known; DepthSigma
// propagates the fit's covariance to a depth.

#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "xray/beam.h"

namespace spreadlab::calibration {

struct FoilMeasurement {
  std::string material = "ti64";
  double nominal_um = 0.0, tolerance_um = 0.0;                   // thickness and its 1σ tolerance
  double transmission = 1.0, sigma = 0.0;                        // measured mean T and its 1σ
  double kv_setting = std::numeric_limits<double>::quiet_NaN();  // NaN: the start path's
};

struct BeamFitOptions {
  std::vector<xray::BeamParameter> parameters = {xray::BeamParameter::kPlateThickness,
                                                 xray::BeamParameter::kTubeVoltage,
                                                 xray::BeamParameter::kEscapeFraction};
  // Prior σ of each parameter, in the parameter's units (see PriorSigma for the defaults).
  std::vector<double> prior_sigma;  // empty: defaults
  // Warn when a singular value of the prior-scaled foil Jacobian is below this: the foils then
  // constrain that combination of parameters less than its prior does.
  double min_singular_value = 1.0;
};

// Default prior σ: plate 200 µm, voltage 3 kV, take-off 5°, escape fraction 0.5, cover 300 µm.
double PriorSigma(xray::BeamParameter p);

struct BeamFitResult {
  xray::BeamOptions beam;  // the start path with the fitted values
  std::vector<std::string> names;
  Eigen::VectorXd start, value, sigma;  // per parameter
  Eigen::MatrixXd covariance, correlation;
  std::vector<bool> determined;         // by the foils (posterior σ < ½ prior σ)
  std::vector<double> singular_values;  // of the prior-scaled foil Jacobian, largest first
  Eigen::MatrixXd right_vectors;        // columns: the parameter directions of those values
  std::vector<double> fitted_thickness_um;
  double chi2 = 0.0;  // foil residuals only
  int foils = 0;
  std::vector<std::string> warnings;
};

// Throws InputError for an empty foil list, a bad thickness or tolerance, T outside (0, 1.5]
// (noise lets a thin foil read above 1) or σ ≤ 0.
BeamFitResult FitBeam(const xray::BeamOptions& start, const std::vector<FoilMeasurement>& foils,
                      const BeamFitOptions& options = {});

// Effective depth (µm) of material `layer` whose transmission through `beam` is T (bisection on
// the forward model; T in (0, 1]).
double DepthFromTransmission(const xray::BeamOptions& beam, const std::string& layer, double t);
// 1σ of that depth from the fit's covariance (numerical derivative in each parameter); NaN
// if the fit has no covariance.
double DepthSigma(const BeamFitResult& fit, const std::vector<xray::BeamParameter>& parameters,
                  const std::string& layer, double t);

}  // namespace spreadlab::calibration

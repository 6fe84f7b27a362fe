#pragma once
// The Ceres settings the response-model solves share (calibrate.cpp, joint.cpp): a dense, silent,
// single-threaded solve to tight tolerances, so that the answer does not depend on the machine's
// threads, and the covariance at the optimum by dense SVD (a pseudo-inverse where singular; the
// callers report a singular one as such).

#include <ceres/ceres.h>

namespace spreadlab::calibration {

inline ceres::Solver::Options TightSolverOptions() {
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  so.num_threads = 1;
  so.function_tolerance = 1e-14;
  so.gradient_tolerance = 1e-14;
  so.parameter_tolerance = 1e-12;
  return so;
}

inline ceres::Covariance::Options CovarianceOptions() {
  ceres::Covariance::Options co;
  co.algorithm_type = ceres::DENSE_SVD;
  co.null_space_rank = -1;
  co.min_reciprocal_condition_number = 1e-14;
  return co;
}

}  // namespace spreadlab::calibration

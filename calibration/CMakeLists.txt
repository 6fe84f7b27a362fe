find_package(Ceres 2.1 REQUIRED)
add_library(spreadlab_calibration
  analytic.cpp
  calibrate.cpp
  compare.cpp
  beam_fit.cpp
  distributions.cpp
  joint.cpp
  report.cpp
  response.cpp)
target_include_directories(spreadlab_calibration PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(spreadlab_calibration PUBLIC spreadlab_layer spreadlab_xray Eigen3::Eigen PRIVATE Ceres::ceres)

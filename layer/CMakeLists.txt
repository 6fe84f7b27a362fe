add_library(spreadlab_layer
  depth_map.cpp
  hdf5_util.cpp
  moments.cpp
  random_layer.cpp
  stats.cpp
  text.cpp
  trend.cpp)
target_include_directories(spreadlab_layer PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(spreadlab_layer PUBLIC Eigen3::Eigen hdf5::hdf5_cpp hdf5::hdf5 PRIVATE PkgConfig::FFTW3)

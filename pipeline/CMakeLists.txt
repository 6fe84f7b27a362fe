add_library(spreadlab_pipeline
  beam_config.cpp
  case_runner.cpp
  cli_calibrate.cpp
  cli_calibrate_beam.cpp
  cli_common.cpp
  cli_invert.cpp
  cli_misc.cpp
  cli_run.cpp
  cli_simulate.cpp
  cli_sweep.cpp
  cli_xray.cpp
  config.cpp
  invert_stage.cpp
  quicklook.cpp
  run_record.cpp
  scene_config.cpp
  spread_stage.cpp
  stage_cache.cpp
  stats_stage.cpp
  synth_stage.cpp
  ${CMAKE_BINARY_DIR}/generated/version.cpp)
add_dependencies(spreadlab_pipeline spreadlab_version_gen)
target_include_directories(spreadlab_pipeline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(spreadlab_pipeline PUBLIC
  spreadlab_layer spreadlab_db spreadlab_xray spreadlab_dem spreadlab_calibration
  CLI11::CLI11 tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json OpenSSL::Crypto
  opencv_core opencv_imgproc opencv_imgcodecs OpenMP::OpenMP_CXX MPI::MPI_CXX)

add_executable(spreadlab main.cpp)
target_link_libraries(spreadlab PRIVATE spreadlab_pipeline)
set_target_properties(spreadlab PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})

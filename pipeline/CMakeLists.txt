add_library(spreadlab_pipeline
  beam_config.cpp
  calibrate_config.cpp
  calibrate_run.cpp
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
  dem_simulator.cpp
  invert_stage.cpp
  pipeline.cpp
  quicklook.cpp
  report.cpp
  run_record.cpp
  scene_config.cpp
  spread_stage.cpp
  stage_cache.cpp
  stats_stage.cpp
  synth_stage.cpp
  ${CMAKE_BINARY_DIR}/generated/version.cpp
  ${CMAKE_BINARY_DIR}/generated/demo_scenes.cpp)
# The demo's scenes are the examples' quick and tiny 45° scenes, compiled in (no copy to keep
# in step).
foreach(v quick tiny)
  file(READ ${PROJECT_SOURCE_DIR}/examples/spread_blade45_ti64_${v}.toml DEMO_SCENE_${v})
endforeach()
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
  ${PROJECT_SOURCE_DIR}/examples/spread_blade45_ti64_quick.toml
  ${PROJECT_SOURCE_DIR}/examples/spread_blade45_ti64_tiny.toml)
configure_file(demo_scenes.cpp.in ${CMAKE_BINARY_DIR}/generated/demo_scenes.cpp @ONLY)
add_dependencies(spreadlab_pipeline spreadlab_version_gen)
target_include_directories(spreadlab_pipeline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(spreadlab_pipeline PUBLIC
  spreadlab_layer spreadlab_db spreadlab_xray spreadlab_dem spreadlab_calibration
  CLI11::CLI11 tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json OpenSSL::Crypto
  opencv_core opencv_imgproc opencv_imgcodecs OpenMP::OpenMP_CXX MPI::MPI_CXX)

add_executable(spreadlab main.cpp ${SPREADLAB_SANITIZER_OPTIONS})
target_link_libraries(spreadlab PRIVATE spreadlab_pipeline)
set_target_properties(spreadlab PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})

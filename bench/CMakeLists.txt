# Benchmarks: each prints a table (speed next to error, cores, commit); --quick runs < 1 min.
foreach(b bench_calibration bench_dem bench_dem_accuracy bench_dem_liggghts bench_layer_stats bench_spread
          bench_xray_accuracy bench_xray_throughput)
  add_executable(${b} ${b}.cpp)
  target_link_libraries(${b} PRIVATE spreadlab_pipeline)
  target_compile_definitions(${b} PRIVATE SPREADLAB_EXE="$<TARGET_FILE:spreadlab>"
                                          SPREADLAB_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endforeach()

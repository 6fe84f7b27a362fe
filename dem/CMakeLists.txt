# The DEM engine (docs/architecture.md): contact law part by part (contact/), options and the
# run's constants, size distribution, the engine's passes — neighbour search (neighbor/), forces
# (force/), integration (integrate/) — behind the facade (engine), scenes, tools and projection.
add_library(spreadlab_dem
  contact/batch.cpp
  contact/normal.cpp
  engine.cpp
  force/blocks.cpp
  force/force_loop.cpp
  force/pair_slots.cpp
  integrate/drift.cpp
  neighbor/neighbor_list.cpp
  neighbor/reorder.cpp
  neighbor/scan.cpp
  options.cpp
  particles.cpp
  projection.cpp
  removal.cpp
  restart.cpp
  run_law.cpp
  scene.cpp
  size_distribution.cpp
  snapshot.cpp
  spread.cpp
  tool.cpp)
target_include_directories(spreadlab_dem PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(spreadlab_dem PUBLIC spreadlab_layer Eigen3::Eigen OpenMP::OpenMP_CXX)
# No errno and no trap assumptions let the contact batch be vectorised (values are unchanged);
# no contraction into fused multiply-adds keeps every instruction-set variant bit-identical.
target_compile_options(spreadlab_dem PRIVATE -fno-math-errno -fno-trapping-math -ffp-contract=off)

/// The private extension module behind the typed Python package (snowpipe._native).
#include <nanobind/nanobind.h>
#include <openvdb/openvdb.h>
#include <tbb/global_control.h>

#include <memory>

namespace nb = nanobind;

void bind_levelset(nb::module_& m);
void bind_deposit(nb::module_& m);
void bind_simulation(nb::module_& m);
void bind_fluid(nb::module_& m);
void bind_exposure(nb::module_& m);
void bind_drift(nb::module_& m);

NB_MODULE(_native, m) {
    openvdb::initialize();
    m.doc() = "snowpipe native core: dual level sets, snow packages, deposition, wind";
    // The Python package's version at build time; snowpipe.core checks it on import.
    m.attr("__version__") = SNOWPIPE_VERSION;
    bind_levelset(m);
    bind_deposit(m);
    bind_drift(m);
    bind_simulation(m);
    bind_fluid(m);
    bind_exposure(m);

    // One process-wide cap; a farm slot's --threads must bound every TBB pool we start.
    static std::unique_ptr<tbb::global_control> thread_cap;
    m.def("set_thread_count", [](int threads) {
        thread_cap.reset();
        if (threads > 0)
            thread_cap = std::make_unique<tbb::global_control>(
                tbb::global_control::max_allowed_parallelism, static_cast<size_t>(threads));
    }, nb::arg("threads"), "Cap TBB at this many threads (0 lifts the cap)");
    m.def("thread_count", [] {
        return tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism);
    });
}

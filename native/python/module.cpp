/// The private extension module behind the typed Python package (snowpipe._native).
#include <nanobind/nanobind.h>
#include <openvdb/openvdb.h>

namespace nb = nanobind;

void bind_levelset(nb::module_& m);
void bind_simulation(nb::module_& m);
void bind_fluid(nb::module_& m);

NB_MODULE(_native, m) {
    openvdb::initialize();
    m.doc() = "snowpipe native core: dual level sets, snow packages, deposition, wind";
    bind_levelset(m);
    bind_simulation(m);
    bind_fluid(m);
}

#include "transport.h"

#include <cmath>

namespace snowpipe {

namespace {
constexpr double kDownwardFacingZ = -0.02;  // n.z below this: the package falls off (paper 4.2)

bool outside(const openvdb::Vec3d& x, const TraceSettings& s)
{
    return x[0] < s.domain_lo[0] || x[1] < s.domain_lo[1] || x[2] < s.domain_lo[2] ||
           x[0] > s.domain_hi[0] || x[1] > s.domain_hi[1] || x[2] > s.domain_hi[2];
}

} // namespace

double package_volume(double r) { return 4.0 / 3.0 * M_PI * r * r * r; }

double SnowPackage::radius() const { return std::cbrt(volume_m3 * 3.0 / (4.0 * M_PI)); }

uint64_t splitmix64(uint64_t& state)
{
    uint64_t z = (state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

double uniform01(uint64_t& state) { return (splitmix64(state) >> 11) * 0x1.0p-53; }

std::vector<SnowPackage> emit_wind_packages(const EmissionPatch& patch, uint64_t first_id,
                                            size_t count, double radius_m, uint64_t seed)
{
    std::vector<SnowPackage> packages(count);
    for (size_t i = 0; i < count; ++i) {
        SnowPackage& p = packages[i];
        p.id = first_id + i;
        p.kind = PackageKind::wind_package;
        p.volume_m3 = package_volume(radius_m);
        uint64_t state = seed * 0xD1B54A32D192ED03ULL ^ (p.id + 1) * 0x9E3779B97F4A7C15ULL;
        splitmix64(state);
        const double u = uniform01(state), v = uniform01(state);
        p.flake.position = openvdb::Vec3d(patch.lo[0] + u * (patch.hi[0] - patch.lo[0]),
                                          patch.lo[1] + v * (patch.hi[1] - patch.lo[1]), patch.z);
        p.flake.velocity = openvdb::Vec3d(0.0);
        p.flake.flutter_phase = 2.0 * M_PI * uniform01(state);
        p.flake.flutter_frequency = 0.5 + uniform01(state);
        p.rng_state = state;
    }
    return packages;
}

double surface_angle_deg(const openvdb::Vec3d& n)
{
    return std::asin(openvdb::math::Clamp(n[2], -1.0, 1.0)) * 180.0 / M_PI;
}

DepositSite stable_deposit_site(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s,
                                const openvdb::Vec3d& n, const ReceiveTest& can_receive,
                                double angle_of_repose_deg, double r, double alpha)
{
    if (!(n.lengthSqr() > 0.0 && surface_angle_deg(n) >= angle_of_repose_deg && can_receive(x_s)))
        return DepositSite{};
    DepositSite site = find_deposit_site(phi_dynamic, x_s, n, r);
    const double h = stable_height(surface_angle_deg(n), angle_of_repose_deg, r);
    if (!site_raises_surface(site, x_s, h, r, alpha)) site.accepted = false;
    return site;
}

TraceResult trace_package(SnowPackage& package, const LevelSetSampler& phi_dynamic,
                          const WindField& wind, const ReceiveTest& can_receive,
                          const TraceSettings& settings)
{
    const double dx = phi_dynamic.voxel_size();
    const double r = package.radius();
    openvdb::Vec3d& x = package.flake.position;
    for (uint32_t local = 0; local < settings.steps_per_trace; ++local, ++package.steps) {
        if (package.steps >= settings.max_steps)
            return {TraceOutcome::stuck, x, openvdb::Vec3d(0.0), openvdb::Vec3d(0.0)};
        if (outside(x, settings))
            return {TraceOutcome::lost, x, openvdb::Vec3d(0.0), openvdb::Vec3d(0.0)};
        if (package.kind == PackageKind::wind_package) {
            const double phi = phi_dynamic.value(x);
            if (phi <= r) {  // collision (paper 4.3); inside counts too, it tunnelled
                x = phi_dynamic.closest_point(x);
                package.kind = PackageKind::slide_package;
                continue;
            }
            // phi is a lower bound of the free distance (clamped to the band), so this step
            // can never jump over a surface.
            const double free_distance = std::max(phi - r, 0.5 * dx);
            const double dt = flake_max_dt(settings.flake, wind, free_distance);
            flake_step(package.flake, wind, settings.flake, dt);
            continue;
        }
        // Slide package: back on the surface first (paper 4.2: CPT before and after each step).
        x = phi_dynamic.closest_point(x);
        const openvdb::Vec3d n = phi_dynamic.normal(x);
        if (n.lengthSqr() == 0.0 || std::abs(phi_dynamic.value(x)) > 0.5 * r + dx) {
            package.kind = PackageKind::wind_package;  // slid off into open air
            package.flake.velocity = openvdb::Vec3d(0.0);
            continue;
        }
        if (n[2] < kDownwardFacingZ) {
            x += n * (r + dx);
            package.kind = PackageKind::wind_package;
            package.flake.velocity = openvdb::Vec3d(0.0);
            continue;
        }
        if (package.must_move) {
            package.must_move = 0;
        } else {
            const DepositSite site = stable_deposit_site(phi_dynamic, x, n, can_receive,
                                                         settings.angle_of_repose_deg, r, settings.alpha);
            if (site.accepted) {
                ++package.steps;
                return {TraceOutcome::stable, x, n, site.center};
            }
        }
        // Move along gravity projected on the tangent plane; on flat ground where the site was
        // rejected (near an edge) or may not keep snow, wander in a seeded random direction.
        openvdb::Vec3d tangent = openvdb::Vec3d(0, 0, -1) + n[2] * n;
        if (tangent.length() < 1e-3) {
            openvdb::Vec3d u, v;
            tangent_basis(n, u, v);
            const double angle = 2.0 * M_PI * uniform01(package.rng_state);
            tangent = std::cos(angle) * u + std::sin(angle) * v;
        }
        tangent.normalize();
        x = phi_dynamic.closest_point(x + dx * tangent);
    }
    return {TraceOutcome::in_flight, x, openvdb::Vec3d(0.0), openvdb::Vec3d(0.0)};
}

} // namespace snowpipe

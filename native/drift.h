/// @file drift.h
/// @brief Drifting snow (saltation), beyond the paper: the wind erodes landed snow where its
/// friction velocity u* exceeds the threshold u*t and drops it where the saltation flux converges
/// (the redistribution Feldman & O'Brien 2002 model; Tominaga et al. 2011 simulate it around a cube).
///
/// The form, on the top-view columns of the level set (sim frame: metres, Z up; masses in kg):
///  - u* from the near-surface wind by the log law, u* = kappa |U_h(z_s)| / ln(z_s / z0), kappa 0.41,
///    z_s one wind cell above the snow (a uniform field: the reference height);
///  - erosion E = A_ero rho_s u* (1 - u*t^2 / u*^2) in kg m^-2 s^-1 where u* > u*t (Tominaga-type
///    models), never more than the snow there holds over the frame;
///  - deposition D = q / L in kg m^-2 s^-1, with L = c rho_a u*t / (A_ero rho_s g): the one length for
///    which the saltation mass flux q (kg m^-1 s^-1) relaxes to Pomeroy & Gray 1990's equilibrium
///    Q = c rho_a u*t (u*^2 - u*t^2) / (g u*), c = 0.68 m/s, over uniform ground (E L = Q);
///  - q carried along the near-surface wind direction, steady over a frame (the wind is steady and
///    L / u is a fraction of a second), div(q) = E - D, solved upwind on the columns; snow that
///    saltates in across the edge of the snow cover carries Q(u*) (the fetch);
///  - the change in snow depth is (D - E) dt / rho_s, dt = storm_duration / frames.
/// A solid that rises more than a voxel above the snow beside it is a wall the grains (hops of a few
/// cm, Pomeroy & Male 1992's layer height h = 0.08436 u*^1.27 m) cannot climb: flux into it drops
/// at its foot. Snow that has piled up against it to within a voxel of its top lets the flux over.
#pragma once

#include "wind.h"

#include <openvdb/openvdb.h>

#include <vector>

namespace snowpipe {

constexpr double kVonKarman = 0.41;
constexpr double kGravity = 9.81;
/// Pomeroy & Gray 1990's saltation coefficient c, m/s.
constexpr double kSaltationCoefficient = 0.68;

struct DriftSettings {
    bool enabled = false;                         ///< drift.mode = "saltation"
    double threshold_friction_velocity_mps = 0.3; ///< u*t
    double roughness_m = 2e-4;                    ///< z0 of the snow surface
    double erosion_coefficient = 7e-4;            ///< A_ero, dimensionless
    double snow_density_kgm3 = 150.0;             ///< rho_s, of the snow that lies and drifts
    double air_density_kgm3 = 1.3;                ///< rho_a
    double frame_duration_s = 150.0;              ///< dt: the storm's duration over the frames
    /// z_s for a wind that does not vary in space (cell_size() infinite), metres: the height its
    /// velocity stands for (wind.reference_height_m).
    double uniform_wind_height_m = 10.0;
};

/// One frame's drift. Volumes are m^3 of snow at rho_s; the books balance exactly:
/// eroded + inflow = deposited + in_transit + outflow (in_transit is 0: the layer is steady).
struct DriftFrame {
    bool active = false;             ///< some u* exceeded u*t, so the snow was changed
    double eroded_m3 = 0.0, deposited_m3 = 0.0, inflow_m3 = 0.0, outflow_m3 = 0.0, in_transit_m3 = 0.0;
    /// What the grid gained (negative: lost) by inside_volume, m^3; differs from deposited - eroded
    /// by the level set's discretization and by columns too thin to take the whole change.
    double applied_m3 = 0.0;
    double u_star_min_mps = 0.0, u_star_max_mps = 0.0;
    int iterations = 0;              ///< sweeps of the steady flux solve
    /// Top-view change in snow depth, metres, nx * ny (row j = y, column i = x), NaN off the snow
    /// cover; column (a, b) is voxel column (i0 + a, j0 + b).
    int i0 = 0, j0 = 0, nx = 0, ny = 0;
    std::vector<float> depth_change_m;
    std::vector<float> friction_velocity_mps;  ///< u* per column, the same layout (NaN off the cover)
};

/// Li & Pomeroy 1997's threshold friction velocity of dry snow at @a temperature_c (degrees C):
/// U_t10 = 9.43 + 0.18 T + 0.0033 T^2 m/s at 10 m, through the log law with roughness @a z0_m.
double li_pomeroy_threshold(double temperature_c, double z0_m);
/// Pomeroy & Gray 1990's equilibrium saltation flux Q(u*), kg m^-1 s^-1 (0 at or below u*t).
double equilibrium_flux(double u_star, double u_star_t, double air_density_kgm3);
/// Pomeroy & Male 1992's saltation layer height h = 0.08436 u*^1.27, metres.
double saltation_height(double u_star);
/// Dry air at 101325 Pa and @a temperature_c, kg/m^3 (ideal gas).
double air_density(double temperature_c);

/// Erode and redeposit the snow between @a phi_static and @a phi_dynamic for one frame of steady
/// @a wind (see the file comment). Changed voxels go into @a changed; renormalize them. Returns an
/// inactive frame, touching nothing, when drift is off or no column's u* exceeds u*t.
DriftFrame drift_snow(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static, const WindField& wind,
                      const DriftSettings& settings, openvdb::MaskGrid& changed);

} // namespace snowpipe

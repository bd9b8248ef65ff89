// GDAL driver DSMTILES: a dsmtiles layer as a Float32 raster in EPSG:3857.
// A thin C++ shim: GDAL's class structure here, everything else in Rust (src/ffi.rs).

#include <cmath>
#include <limits>
#include <memory>
#include <vector>

#include "cpl_string.h"
#include "gdal_pam.h"
#include "gdal_priv.h"
#include "ogr_spatialref.h"

struct Connection;  // Rust: crate::connection::Connection

extern "C" {
int dsmtiles_identify(const char *filename);
const char *dsmtiles_connection_prefix();
Connection *dsmtiles_open(const char *name, const char *const *options, char *err, size_t err_len);
void dsmtiles_close(Connection *connection);
int dsmtiles_level_count(const Connection *connection);
int dsmtiles_level(const Connection *connection, int level, int *zoom, int *width_px, int *height_px);
void dsmtiles_geotransform(const Connection *connection, double *out);
int dsmtiles_height_range(const Connection *connection, double *min_m, double *max_m);
const char *dsmtiles_height_label(const Connection *connection, int which);
int dsmtiles_read_block(const Connection *connection, int level, int block_x, int block_y, float *buf, char *err,
                        size_t err_len);
void dsmtiles_prefetch_blocks(const Connection *connection, int level, int bx0, int by0, int bx1, int by1);
}

namespace {

constexpr int kBlockPx = 256;
constexpr size_t kErrLen = 2048;

class DSMTILESDataset;

class DSMTILESRasterBand final : public GDALPamRasterBand {
  public:
    DSMTILESRasterBand(DSMTILESDataset *dataset, int level);

    CPLErr IReadBlock(int block_x, int block_y, void *data) override;
    CPLErr IRasterIO(GDALRWFlag rw, int x_off, int y_off, int x_size, int y_size, void *data, int buf_x_size,
                     int buf_y_size, GDALDataType buf_type, GSpacing pixel_space, GSpacing line_space,
                     GDALRasterIOExtraArg *extra) override;
    double GetNoDataValue(int *success) override;
    const char *GetUnitType() override;
    int GetOverviewCount() override;
    GDALRasterBand *GetOverview(int index) override;
    CPLErr ComputeRasterMinMax(int approx_ok, double *min_max) override;

  private:
    int level_;
};

class DSMTILESDataset final : public GDALPamDataset {
  public:
    ~DSMTILESDataset() override;
    static GDALDataset *Open(GDALOpenInfo *open_info);
    static int Identify(GDALOpenInfo *open_info) { return dsmtiles_identify(open_info->pszFilename); }

    CPLErr GetGeoTransform(double *transform) override;
    const OGRSpatialReference *GetSpatialRef() const override { return &srs_; }

    const Connection *connection() const { return connection_; }
    DSMTILESDataset *overview(int index) const {
        return index >= 0 && index < static_cast<int>(overviews_.size()) ? overviews_[index].get() : nullptr;
    }
    int overview_count() const { return static_cast<int>(overviews_.size()); }
    bool height_range(double *min_m, double *max_m) const {
        return dsmtiles_height_range(connection_, min_m, max_m) != 0;
    }

  private:
    DSMTILESDataset(Connection *connection, int level, bool owns_connection);
    bool Init();

    Connection *connection_;
    int level_;
    bool owns_connection_;
    double geotransform_[6] = {0, 1, 0, 0, 0, -1};
    OGRSpatialReference srs_;
    std::vector<std::unique_ptr<DSMTILESDataset>> overviews_;
};

DSMTILESDataset::DSMTILESDataset(Connection *connection, int level, bool owns_connection)
    : connection_(connection), level_(level), owns_connection_(owns_connection) {
    srs_.importFromEPSG(3857);
    srs_.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
}

DSMTILESDataset::~DSMTILESDataset() {
    FlushCache(true);
    overviews_.clear();
    if (owns_connection_) dsmtiles_close(connection_);
}

bool DSMTILESDataset::Init() {
    int zoom = 0, width = 0, height = 0;
    if (!dsmtiles_level(connection_, level_, &zoom, &width, &height)) return false;
    nRasterXSize = width;
    nRasterYSize = height;
    double full[6];
    dsmtiles_geotransform(connection_, full);
    int full_zoom = 0, full_w = 0, full_h = 0;
    dsmtiles_level(connection_, 0, &full_zoom, &full_w, &full_h);
    const double scale = std::ldexp(1.0, full_zoom - zoom);
    geotransform_[0] = full[0];
    geotransform_[1] = full[1] * scale;
    geotransform_[3] = full[3];
    geotransform_[5] = full[5] * scale;
    SetBand(1, new DSMTILESRasterBand(this, level_));
    SetMetadataItem("ZOOM", CPLSPrintf("%d", zoom));
    const char *reference = dsmtiles_height_label(connection_, 1);
    if (reference[0] != '\0') SetMetadataItem("VERTICAL_REFERENCE", reference);
    return true;
}

CPLErr DSMTILESDataset::GetGeoTransform(double *transform) {
    std::copy(geotransform_, geotransform_ + 6, transform);
    return CE_None;
}

GDALDataset *DSMTILESDataset::Open(GDALOpenInfo *open_info) {
    if (!Identify(open_info) || open_info->eAccess == GA_Update) {
        if (open_info->eAccess == GA_Update)
            CPLError(CE_Failure, CPLE_NotSupported, "DSMTILES: the driver is read-only");
        return nullptr;
    }
    char err[kErrLen] = {0};
    Connection *connection = dsmtiles_open(open_info->pszFilename, open_info->papszOpenOptions, err, kErrLen);
    if (connection == nullptr) {
        CPLError(CE_Failure, CPLE_OpenFailed, "DSMTILES: %s", err);
        return nullptr;
    }
    auto dataset = std::unique_ptr<DSMTILESDataset>(new DSMTILESDataset(connection, 0, true));
    if (!dataset->Init()) {
        CPLError(CE_Failure, CPLE_OpenFailed, "DSMTILES: the layer has no usable zoom level");
        return nullptr;
    }
    const int levels = dsmtiles_level_count(connection);
    for (int level = 1; level < levels; ++level) {
        auto overview = std::unique_ptr<DSMTILESDataset>(new DSMTILESDataset(connection, level, false));
        if (overview->Init()) dataset->overviews_.push_back(std::move(overview));
    }
    dataset->SetDescription(open_info->pszFilename);
    dataset->TryLoadXML();
    return dataset.release();
}

DSMTILESRasterBand::DSMTILESRasterBand(DSMTILESDataset *dataset, int level) : level_(level) {
    poDS = dataset;
    nBand = 1;
    eDataType = GDT_Float32;
    nBlockXSize = kBlockPx;
    nBlockYSize = kBlockPx;
    SetDescription(dsmtiles_height_label(dataset->connection(), 0));
}

CPLErr DSMTILESRasterBand::IReadBlock(int block_x, int block_y, void *data) {
    auto *dataset = static_cast<DSMTILESDataset *>(poDS);
    char err[kErrLen] = {0};
    const int status =
        dsmtiles_read_block(dataset->connection(), level_, block_x, block_y, static_cast<float *>(data), err, kErrLen);
    if (status < 0) {
        CPLError(CE_Failure, CPLE_AppDefined, "DSMTILES: %s", err);
        return CE_Failure;
    }
    return CE_None;
}

CPLErr DSMTILESRasterBand::IRasterIO(GDALRWFlag rw, int x_off, int y_off, int x_size, int y_size, void *data,
                                     int buf_x_size, int buf_y_size, GDALDataType buf_type, GSpacing pixel_space,
                                     GSpacing line_space, GDALRasterIOExtraArg *extra) {
    // A downsampling read is served from an overview by GDAL: prefetch only at the level
    // that will really be read.
    const bool downsampling = buf_x_size < x_size || buf_y_size < y_size;
    if (rw == GF_Read && !(downsampling && GetOverviewCount() > 0) && x_size > 0 && y_size > 0) {
        auto *dataset = static_cast<DSMTILESDataset *>(poDS);
        dsmtiles_prefetch_blocks(dataset->connection(), level_, x_off / kBlockPx, y_off / kBlockPx,
                                 (x_off + x_size - 1) / kBlockPx, (y_off + y_size - 1) / kBlockPx);
    }
    return GDALPamRasterBand::IRasterIO(rw, x_off, y_off, x_size, y_size, data, buf_x_size, buf_y_size, buf_type,
                                        pixel_space, line_space, extra);
}

double DSMTILESRasterBand::GetNoDataValue(int *success) {
    if (success != nullptr) *success = TRUE;
    return std::numeric_limits<double>::quiet_NaN();
}

const char *DSMTILESRasterBand::GetUnitType() {
    return dsmtiles_height_label(static_cast<DSMTILESDataset *>(poDS)->connection(), 2);
}

int DSMTILESRasterBand::GetOverviewCount() {
    if (level_ != 0) return 0;
    return static_cast<DSMTILESDataset *>(poDS)->overview_count();
}

GDALRasterBand *DSMTILESRasterBand::GetOverview(int index) {
    if (level_ != 0) return nullptr;
    DSMTILESDataset *overview = static_cast<DSMTILESDataset *>(poDS)->overview(index);
    return overview != nullptr ? overview->GetRasterBand(1) : nullptr;
}

// With approximation allowed, the layer's height range as the server reports it, so that
// a client's default min/max never forces computing every full-resolution tile.
CPLErr DSMTILESRasterBand::ComputeRasterMinMax(int approx_ok, double *min_max) {
    double lo = 0, hi = 0;
    if (approx_ok && static_cast<DSMTILESDataset *>(poDS)->height_range(&lo, &hi)) {
        min_max[0] = lo;
        min_max[1] = hi;
        return CE_None;
    }
    return GDALPamRasterBand::ComputeRasterMinMax(approx_ok, min_max);
}

}  // namespace

// Called from the exported Rust entry point GDALRegister_DSMTILES (a cdylib exports only
// Rust symbols, so the C++ object is linked in through this call).
extern "C" void dsmtiles_register_driver() {
    if (!GDAL_CHECK_VERSION("DSMTILES")) return;
    if (GDALGetDriverByName("DSMTILES") != nullptr) return;

    GDALDriver *driver = new GDALDriver();
    driver->SetDescription("DSMTILES");
    driver->SetMetadataItem(GDAL_DCAP_RASTER, "YES");
    driver->SetMetadataItem(GDAL_DMD_LONGNAME, "dsmtiles DSM tile server");
    driver->SetMetadataItem(GDAL_DMD_CONNECTION_PREFIX, dsmtiles_connection_prefix());
    driver->SetMetadataItem(
        GDAL_DMD_OPENOPTIONLIST,
        "<OpenOptionList>"
        "  <Option name='MAXZOOM' type='int' description='Zoom level of the full resolution (default: the layer maxzoom)'/>"
        "  <Option name='TIMEOUT' type='int' description='HTTP timeout in seconds' default='60'/>"
        "  <Option name='MAX_CONNECTIONS' type='int' description='Parallel tile requests' default='4'/>"
        "  <Option name='USERPWD' type='string' description='user:password for HTTP basic authentication'/>"
        "  <Option name='TOKEN' type='string' description='Bearer token sent in the Authorization header'/>"
        "  <Option name='HEIGHTS' type='string-select' description='Heights above the ellipsoid or the EGM96 geoid' default='ELLIPSOID'>"
        "    <Value>ELLIPSOID</Value><Value>EGM96</Value>"
        "  </Option>"
        "  <Option name='VALUES' type='string-select' description='The heights, or their confidence (0 to 1)' default='HEIGHTS'>"
        "    <Value>HEIGHTS</Value><Value>CONFIDENCE</Value>"
        "  </Option>"
        "</OpenOptionList>");
    driver->pfnIdentify = DSMTILESDataset::Identify;
    driver->pfnOpen = DSMTILESDataset::Open;
    GetGDALDriverManager()->RegisterDriver(driver);
}

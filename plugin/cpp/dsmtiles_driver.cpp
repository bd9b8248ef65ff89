// GDAL driver DSMTILES: thin C++ shim; all logic lives in Rust (src/lib.rs).
#include "gdal_priv.h"
#include "cpl_string.h"

extern "C" int dsmtiles_identify(const char *filename);
extern "C" const char *dsmtiles_connection_prefix();

static int DSMTILESIdentify(GDALOpenInfo *open_info) {
    return dsmtiles_identify(open_info->pszFilename);
}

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
    driver->pfnIdentify = DSMTILESIdentify;
    GetGDALDriverManager()->RegisterDriver(driver);
}

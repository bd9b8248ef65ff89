openapi: 3.1.0
info:
  title: dsmtiles
  description: Digital Surface Models from satellite stereo, computed lazily per tile. Tiles follow WebMercatorQuad (EPSG:3857) with XYZ addressing; errors are RFC 9457 problem+json.
  license:
    name: MIT OR Apache-2.0
    identifier: MIT OR Apache-2.0
  version: 0.1.0
paths:
  /:
    get:
      tags:
      - crate::pages
      summary: 'An HTML index of the served layers: each with its viewer, TileJSON and GDAL WMS links.'
      operationId: index
      responses:
        '200':
          description: HTML index of the layers
          content:
            text/html:
              schema:
                type: string
  /assets/viewer.css:
    get:
      tags:
      - crate::pages
      summary: The pages' style sheet.
      operationId: viewer_css
      responses:
        '200':
          description: CSS
          content:
            text/css:
              schema:
                type: string
  /assets/viewer.js:
    get:
      tags:
      - crate::pages
      summary: The viewer's script.
      operationId: viewer_js
      responses:
        '200':
          description: JavaScript
          content:
            text/javascript:
              schema:
                type: string
  /health:
    get:
      tags: []
      summary: Liveness and the versions of the native libraries the service runs with.
      operationId: health
      responses:
        '200':
          description: Service is up
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /jobs:
    post:
      tags:
      - jobs
      summary: 'Start computing the DSM (or DTM, nDSM, orthophoto) of an area: bbox or GeoJSON polygon, resolution, CRS.'
      operationId: create_job
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/JobRequest'
        required: true
      responses:
        '202':
          description: Job accepted
          headers:
            Location:
              schema:
                type: string
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobInfo'
        '400':
          description: Malformed JSON
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: AOI area or output pixels over the server's limits
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: Body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid AOI, resolution, CRS or fields, or an orthophoto asked of a layer without images
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /jobs/{id}:
    get:
      tags:
      - jobs
      summary: State and progress of a job.
      operationId: get_job
      parameters:
      - name: id
        in: path
        description: Job id
        required: true
        schema:
          type: string
      responses:
        '200':
          description: Job state
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobInfo'
        '404':
          description: Unknown job
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
    delete:
      tags:
      - jobs
      summary: Cancel a job that is still running, or forget a finished one and delete its result.
      operationId: delete_job
      parameters:
      - name: id
        in: path
        description: Job id
        required: true
        schema:
          type: string
      responses:
        '200':
          description: Job cancelled or removed; its last state
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobInfo'
        '404':
          description: Unknown job
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /jobs/{id}/dsm.tif:
    get:
      tags:
      - jobs
      summary: The job's DSM as a Cloud-Optimised GeoTIFF (Float32, NaN nodata), once it succeeded.
      operationId: job_dsm
      parameters:
      - name: id
        in: path
        description: Job id
        required: true
        schema:
          type: string
      responses:
        '200':
          description: Cloud-Optimised GeoTIFF
          content:
            image/tiff; application=geotiff; profile=cloud-optimized:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '404':
          description: Unknown job
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: The job has not succeeded (yet)
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers:
    get:
      tags: []
      summary: The layers this server serves.
      operationId: list_layers
      responses:
        '200':
          description: Served layers
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/LayerInfo'
  /layers/{layer}/compare:
    post:
      tags:
      - crate::comparison
      summary: |-
        Compares a layer's heights with a reference layer's inside a GeoJSON Polygon or
        MultiPolygon.
      operationId: compare_layers
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CompareRequest'
        required: true
      responses:
        '200':
          description: The differences' figures
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LayerComparison'
        '400':
          description: Malformed JSON
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer or reference
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The area needs too many tiles
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: Body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid geometry, zoom or tolerances
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/contours:
    get:
      tags:
      - crate::contours
      summary: Contour lines of the heights in a box, as GeoJSON.
      operationId: contours
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: bbox
        in: query
        description: |-
          The box: `west,south,east,north` (degrees, WGS 84), e.g.
          `55.449,-20.901,55.452,-20.898`.
        required: true
        schema:
          type: string
          pattern: ^-?[0-9]+(\.[0-9]+)?(,-?[0-9]+(\.[0-9]+)?){3}$
      - name: interval_m
        in: query
        description: |-
          Height between lines (m). Default: 1, 2, 2.5 or 5 × 10ⁿ m, about 20 levels over
          the box's heights.
        required: false
        schema:
          type: number
          format: double
          exclusiveMinimum: 0
      - name: offset_m
        in: query
        description: Lines at `offset_m + k × interval_m` for every integer k (m); default 0.
        required: false
        schema:
          type: number
          format: double
      - name: heights
        in: query
        description: Heights above the ellipsoid (default, as the layer holds them) or the EGM96 geoid.
        required: false
        schema:
          type: string
          description: Where heights are measured from.
          enum:
          - ellipsoid
          - egm96
      - name: zoom
        in: query
        description: |-
          Zoom of the tiles whose pixels the lines are drawn through; default the finest with
          at most 64 tiles over the box.
        required: false
        schema:
          type: integer
          format: int32
          maximum: 30
          minimum: 0
      responses:
        '200':
          description: The lines, one feature each
          content:
            application/geo+json:
              schema:
                $ref: '#/components/schemas/ContourCollection'
        '400':
          description: Missing or malformed bbox, or a parameter that is not a number
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The box needs too many tiles, levels or line pieces
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A box outside Web Mercator or inverted, an interval not above 0, a zoom outside the layer's
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/gdal_wms.xml:
    get:
      tags: []
      summary: |-
        A `<GDAL_WMS>` service description of a layer: GDAL's own WMS driver (any GDAL tool,
        QGIS) reads it as a Float32 EPSG:3857 raster with overviews over the layer's GeoTIFF
        tiles (heights, or with `?values=confidence` their confidence), without the DSMTILES
        plugin: `gdalinfo http://HOST/layers/LAYER/gdal_wms.xml`.
      operationId: gdal_wms
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: heights
        in: query
        description: 'Heights the described tiles give: above the ellipsoid (default) or the EGM96 geoid.'
        required: false
        schema:
          type: string
          description: Where heights are measured from.
          enum:
          - ellipsoid
          - egm96
      - name: values
        in: query
        description: |-
          What the described raster holds: the heights (default) or their confidence (0–1,
          the `.confidence.tif` tiles).
        required: false
        schema:
          type: string
          description: What a GDAL WMS description's raster holds.
          enum:
          - heights
          - confidence
      responses:
        '200':
          description: GDAL WMS service description (TMS mini-driver)
          content:
            application/xml:
              schema:
                type: string
        '400':
          description: Bad query
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/point:
    get:
      tags: []
      summary: Bilinear elevation and confidence at a longitude/latitude.
      operationId: point
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: lon
        in: query
        description: Longitude (degrees, WGS 84), −180 to 180.
        required: true
        schema:
          type: number
          format: double
          maximum: 180
          minimum: -180
      - name: lat
        in: query
        description: Latitude (degrees, WGS 84), within Web Mercator's ±85.0511°.
        required: true
        schema:
          type: number
          format: double
          maximum: 85.05112877980659
          minimum: -85.05112877980659
      - name: heights
        in: query
        description: Height above the ellipsoid (default, as the layer holds it) or the EGM96 geoid.
        required: false
        schema:
          type: string
          description: Where heights are measured from.
          enum:
          - ellipsoid
          - egm96
      responses:
        '200':
          description: Elevation
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PointElevation'
        '400':
          description: Missing or invalid lon/lat
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or no data at this position
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/profile:
    post:
      tags:
      - crate::profile
      summary: Heights along a GeoJSON LineString or at the points of a MultiPoint.
      operationId: profile
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/ProfileRequest'
        required: true
      responses:
        '200':
          description: Samples, in order
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Profile'
            application/geo+json:
              schema: {}
            text/csv:
              schema:
                type: string
        '400':
          description: Malformed JSON
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: Too many samples or tiles
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: Body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid geometry or step
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/statistics:
    post:
      tags:
      - crate::statistics
      summary: Statistics of the heights inside a GeoJSON Polygon or MultiPolygon.
      operationId: statistics
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/StatisticsRequest'
        required: true
      responses:
        '200':
          description: Statistics of the cells inside the area
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/AreaStatistics'
        '400':
          description: Malformed JSON
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The area needs too many tiles
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: Body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid geometry, zoom or base
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tilejson.json:
    get:
      tags: []
      summary: TileJSON 3.0.0 for a layer, for MapLibre/Mapbox terrain sources and QGIS.
      operationId: tilejson
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: format
        in: query
        description: Tile encoding the `tiles` URLs use (default png = Terrain-RGB).
        required: false
        schema:
          $ref: '#/components/schemas/TileJsonFormat'
      - name: heights
        in: query
        description: 'Heights the `tiles` URLs give: above the ellipsoid (default) or the EGM96 geoid.'
        required: false
        schema:
          type: string
          description: Where heights are measured from.
          enum:
          - ellipsoid
          - egm96
      - name: interval_m
        in: query
        description: |-
          For `format=contours`: the height between lines (m); default about 20 levels over
          the layer's heights. The `tiles` URLs carry it, so every tile has the same levels.
        required: false
        schema:
          type: number
          format: double
          exclusiveMinimum: 0
      - name: azimuth_deg
        in: query
        description: 'For hillshades: where the sun is, degrees clockwise from north (default 315).'
        required: false
        schema:
          type: number
          format: double
          maximum: 360
          minimum: 0
      - name: altitude_deg
        in: query
        description: 'For hillshades: how high the sun is, degrees above the horizon (default 45).'
        required: false
        schema:
          type: number
          format: double
          maximum: 90
          minimum: 0
      - name: z_factor
        in: query
        description: 'For hillshades: the heights'' vertical exaggeration (default 1; above 1 for subtle relief).'
        required: false
        schema:
          type: number
          format: double
          maximum: 10000
          minimum: 0.001
      responses:
        '200':
          description: TileJSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TileJson'
        '400':
          description: Bad query
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: interval_m not a positive number, or a lighting value out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.aspect.tif:
    get:
      tags: []
      summary: 'Aspect GeoTIFF tile, 256 px, EPSG:3857: Float32 degrees clockwise from north (0 ≤ a < 360), the compass direction the surface faces downhill (Horn''s gradient, as gdaldem aspect), NaN where flat or without data, computed with the neighbouring tiles'' edges.'
      operationId: tile_aspect_tif
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Aspect GeoTIFF tile, 256 px, EPSG:3857: Float32 degrees clockwise from north (0 ≤ a < 360), the compass direction the surface faces downhill (Horn''s gradient, as gdaldem aspect), NaN where flat or without data, computed with the neighbouring tiles'' edges.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.confidence.tif:
    get:
      tags: []
      summary: 'Confidence GeoTIFF tile, 256 px, EPSG:3857: Float32 0 to 1 per pixel, how far the height is to be trusted (stereo layers: the share of pairwise DSMs supporting it, divided by 1 + their spread in metres; 1 where a DSM raster has data), NaN or 0 where there is no height.'
      operationId: tile_confidence
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Confidence GeoTIFF tile, 256 px, EPSG:3857: Float32 0 to 1 per pixel, how far the height is to be trusted (stereo layers: the share of pairwise DSMs supporting it, divided by 1 + their spread in metres; 1 where a DSM raster has data), NaN or 0 where there is no height.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.contours.mvt:
    get:
      tags: []
      summary: Documents the contour vector tiles, served by [`tile`].
      operationId: tile_contours
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: interval_m
        in: query
        description: Height between lines (m); default the same on every tile of the layer, about 20 levels over its heights (TileJSON `?format=contours` names it)
        required: false
        schema:
          type: number
          format: double
          exclusiveMinimum: 0
      - name: offset_m
        in: query
        description: Lines at offset_m + k × interval_m (m); default 0
        required: false
        schema:
          type: number
          format: double
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` an empty vector tile'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Mapbox Vector Tile 2.1, extent 4096: layer `contours`, one MultiLineString per level with `elev_m` (m) and `index` (every fifth level from offset_m); clipped to the tile, lines continuing into the neighbouring tiles'
          headers:
            Cache-Control:
              schema:
                type: string
          content:
            application/vnd.mapbox-vector-tile:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile holds no data
        '400':
          description: z, x or y is not an integer, or a bad parameter
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix or below the layer's zooms
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: interval_m too small for the tile's heights
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: interval_m not above 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.hillshade.png:
    get:
      tags: []
      summary: 'Hillshade PNG tile, 256 px, for display: grey and alpha, Horn''s gradient, by default sun at azimuth 315°, altitude 45° (as gdaldem hillshade; azimuth_deg, altitude_deg and z_factor as its -az, -alt and -z), shaded with the neighbouring tiles'' edges so tiles join without seams; transparent where there is no data.'
      operationId: tile_hillshade
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      - name: azimuth_deg
        in: query
        description: 'For hillshades: where the sun is, degrees clockwise from north (default 315).'
        required: false
        schema:
          type: number
          format: double
          maximum: 360
          minimum: 0
      - name: altitude_deg
        in: query
        description: 'For hillshades: how high the sun is, degrees above the horizon (default 45).'
        required: false
        schema:
          type: number
          format: double
          maximum: 90
          minimum: 0
      - name: z_factor
        in: query
        description: 'For hillshades: the heights'' vertical exaggeration (default 1; above 1 for subtle relief).'
        required: false
        schema:
          type: number
          format: double
          maximum: 10000
          minimum: 0.001
      responses:
        '200':
          description: 'Hillshade PNG tile, 256 px, for display: grey and alpha, Horn''s gradient, by default sun at azimuth 315°, altitude 45° (as gdaldem hillshade; azimuth_deg, altitude_deg and z_factor as its -az, -alt and -z), shaded with the neighbouring tiles'' edges so tiles join without seams; transparent where there is no data.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.ortho.png:
    get:
      tags: []
      summary: 'Orthophoto PNG tile, 256 px, for display (layers computed from images; 404 for a layer read from a DSM raster): grey and alpha, the layer''s images laid on the tile''s heights as a true orthophoto, each pixel from the most nadir image that sees it (rays traced over the tile and its neighbours), the values of the layer''s `image_display_range` black and white; transparent where no image sees the ground or there is no height. `heights` does not change it.'
      operationId: tile_ortho
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Orthophoto PNG tile, 256 px, for display (layers computed from images; 404 for a layer read from a DSM raster): grey and alpha, the layer''s images laid on the tile''s heights as a true orthophoto, each pixel from the most nadir image that sees it (rays traced over the tile and its neighbours), the values of the layer''s `image_display_range` black and white; transparent where no image sees the ground or there is no height. `heights` does not change it.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.png:
    get:
      tags: []
      summary: 'Mapbox Terrain-RGB PNG tile, 256 px: h = −10000 + (R·65536 + G·256 + B)·0.1.'
      operationId: tile_png
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Mapbox Terrain-RGB PNG tile, 256 px: h = −10000 + (R·65536 + G·256 + B)·0.1.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.slope.png:
    get:
      tags: []
      summary: 'Slope PNG tile, 256 px, for display: RGBA, the slope (Horn''s gradient, as gdaldem slope) in the colours of the legend of TileJSON `?format=slope` (light flat, dark steep: 0, 5, 15, 30, 45, 60, 90°), computed with the neighbouring tiles'' edges so tiles join without seams; transparent where there is no data.'
      operationId: tile_slope
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Slope PNG tile, 256 px, for display: RGBA, the slope (Horn''s gradient, as gdaldem slope) in the colours of the legend of TileJSON `?format=slope` (light flat, dark steep: 0, 5, 15, 30, 45, 60, 90°), computed with the neighbouring tiles'' edges so tiles join without seams; transparent where there is no data.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.slope.tif:
    get:
      tags: []
      summary: 'Slope GeoTIFF tile, 256 px, EPSG:3857: Float32 degrees from horizontal (0–90, Horn''s gradient, as gdaldem slope), NaN nodata, computed with the neighbouring tiles'' edges.'
      operationId: tile_slope_tif
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Slope GeoTIFF tile, 256 px, EPSG:3857: Float32 degrees from horizontal (0–90, Horn''s gradient, as gdaldem slope), NaN nodata, computed with the neighbouring tiles'' edges.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.terrarium.png:
    get:
      tags: []
      summary: 'Terrarium PNG tile, 256 px: h = R·256 + G + B/256 − 32768.'
      operationId: tile_terrarium
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: 'Terrarium PNG tile, 256 px: h = R·256 + G + B/256 − 32768.'
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}.tif:
    get:
      tags: []
      summary: Float32 GeoTIFF tile, 256 px, EPSG:3857, NaN nodata, single band.
      operationId: tile_tif
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Float32 GeoTIFF tile, 256 px, EPSG:3857, NaN nodata, single band.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.aspect.tif:
    get:
      tags: []
      summary: Aspect GeoTIFF tile, 512 px.
      operationId: tile_aspect_tif_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Aspect GeoTIFF tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.confidence.tif:
    get:
      tags: []
      summary: Confidence GeoTIFF tile, 512 px.
      operationId: tile_confidence_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Confidence GeoTIFF tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.hillshade.png:
    get:
      tags: []
      summary: Hillshade PNG tile, 512 px.
      operationId: tile_hillshade_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      - name: azimuth_deg
        in: query
        description: 'For hillshades: where the sun is, degrees clockwise from north (default 315).'
        required: false
        schema:
          type: number
          format: double
          maximum: 360
          minimum: 0
      - name: altitude_deg
        in: query
        description: 'For hillshades: how high the sun is, degrees above the horizon (default 45).'
        required: false
        schema:
          type: number
          format: double
          maximum: 90
          minimum: 0
      - name: z_factor
        in: query
        description: 'For hillshades: the heights'' vertical exaggeration (default 1; above 1 for subtle relief).'
        required: false
        schema:
          type: number
          format: double
          maximum: 10000
          minimum: 0.001
      responses:
        '200':
          description: Hillshade PNG tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.ortho.png:
    get:
      tags: []
      summary: Orthophoto PNG tile, 512 px.
      operationId: tile_ortho_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Orthophoto PNG tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.png:
    get:
      tags: []
      summary: Mapbox Terrain-RGB PNG tile, 512 px.
      operationId: tile_png_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Mapbox Terrain-RGB PNG tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.slope.png:
    get:
      tags: []
      summary: Slope PNG tile, 512 px.
      operationId: tile_slope_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Slope PNG tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.slope.tif:
    get:
      tags: []
      summary: Slope GeoTIFF tile, 512 px.
      operationId: tile_slope_tif_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Slope GeoTIFF tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.terrarium.png:
    get:
      tags: []
      summary: Terrarium PNG tile, 512 px.
      operationId: tile_terrarium_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Terrarium PNG tile, 512 px.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/png:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/tiles/{z}/{x}/{y}@2x.tif:
    get:
      tags: []
      summary: Float32 GeoTIFF tile, 512 px, EPSG:3857, NaN nodata, single band.
      operationId: tile_tif_2x
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      - name: z
        in: path
        description: Zoom level, 0–30
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        description: Column, 0 to 2^z − 1, west to east
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        description: Row, 0 to 2^z − 1, north to south
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: empty
        in: query
        description: 'Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata'
        required: false
        schema:
          $ref: '#/components/schemas/EmptyTile'
      - name: heights
        in: query
        description: Heights above the ellipsoid (default) or the EGM96 geoid
        required: false
        schema:
          $ref: '#/components/schemas/Heights'
      responses:
        '200':
          description: Float32 GeoTIFF tile, 512 px, EPSG:3857, NaN nodata, single band.
          headers:
            Cache-Control:
              schema:
                type: string
            ETag:
              schema:
                type: string
          content:
            image/tiff; application=geotiff:
              schema:
                type: array
                items:
                  type: integer
                  format: int32
                  minimum: 0
        '204':
          description: The tile is wholly outside the layer's coverage
        '304':
          description: Not modified (If-None-Match matched the ETag)
        '400':
          description: z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown layer, or z/x/y outside the tile matrix
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: A hillshade's azimuth_deg, altitude_deg or z_factor out of range
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Compute queue full; retry after Retry-After seconds
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /layers/{layer}/viewer:
    get:
      tags:
      - crate::pages
      summary: |-
        A map of the layer in the browser: colour relief and hillshade, or slope, from its GeoTIFF tiles,
        the height under the pointer, and profiles along lines drawn on it.
      operationId: viewer
      parameters:
      - name: layer
        in: path
        description: Layer name
        required: true
        schema:
          type: string
      responses:
        '200':
          description: HTML map viewer
          content:
            text/html:
              schema:
                type: string
        '404':
          description: Unknown layer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /metrics:
    get:
      tags: []
      summary: |-
        Prometheus metrics: requests by status, tile cache hits/misses per zoom, computations,
        time per stage, compute queue depth.
      operationId: metrics
      responses:
        '200':
          description: Prometheus text exposition format
          content:
            text/plain:
              schema:
                type: string
  /wmts/1.0.0/WMTSCapabilities.xml:
    get:
      tags: []
      summary: |-
        OGC WMTS 1.0.0 capabilities (RESTful) of every layer's hillshade and slope tiles (styles), for WMTS clients
        (ArcGIS, QGIS, OpenLayers, GDAL's WMTS driver): `gdalinfo WMTS:http://HOST/wmts/1.0.0/WMTSCapabilities.xml`.
      operationId: wmts_capabilities
      responses:
        '200':
          description: WMTS capabilities document
          content:
            application/xml:
              schema:
                type: string
components:
  schemas:
    AoiGeometry:
      oneOf:
      - type: object
        required:
        - coordinates
        - type
        properties:
          coordinates:
            type: array
            items:
              type: array
              items:
                type: array
                items:
                  type: number
                  format: double
          type:
            type: string
            enum:
            - Polygon
      - type: object
        required:
        - coordinates
        - type
        properties:
          coordinates:
            type: array
            items:
              type: array
              items:
                type: array
                items:
                  type: array
                  items:
                    type: number
                    format: double
          type:
            type: string
            enum:
            - MultiPolygon
      description: |-
        A GeoJSON Polygon or MultiPolygon (lon/lat, WGS 84). A polygon is an outer ring, then
        holes; each position is [longitude, latitude] (an altitude, if given, is ignored).
    AreaGeometry:
      oneOf:
      - type: object
        required:
        - coordinates
        - type
        properties:
          coordinates:
            type: array
            items:
              type: array
              items:
                $ref: '#/components/schemas/Position'
            minItems: 1
          type:
            type: string
            enum:
            - Polygon
      - type: object
        required:
        - coordinates
        - type
        properties:
          coordinates:
            type: array
            items:
              type: array
              items:
                type: array
                items:
                  $ref: '#/components/schemas/Position'
            minItems: 1
          type:
            type: string
            enum:
            - MultiPolygon
      description: |-
        The area: a GeoJSON Polygon or MultiPolygon (WGS 84 degrees; first ring outer, the
        others holes; rings closed).
    AreaStatistics:
      type: object
      description: Statistics of the cells inside the area; the heights' figures are null without data.
      required:
      - layer
      - heights
      - zoom
      - cell_size_m
      - cells
      - valid
      - valid_area_m2
      properties:
        base_m:
          type:
          - number
          - 'null'
          format: double
        cell_size_m:
          type: number
          format: double
          description: Ground size of a cell at the area's centre (m).
        cells:
          type: integer
          description: Cells whose centre is inside the area (and inside the layer's bounds).
          minimum: 0
        heights:
          $ref: '#/components/schemas/Heights'
        layer:
          type: string
        max_m:
          type:
          - number
          - 'null'
          format: float
        mean_m:
          type:
          - number
          - 'null'
          format: double
          description: Mean, standard deviation and median of the cells' heights (each cell counts once).
        median_m:
          type:
          - number
          - 'null'
          format: float
        min_m:
          type:
          - number
          - 'null'
          format: float
        std_m:
          type:
          - number
          - 'null'
          format: double
        valid:
          type: integer
          description: Of those, cells with a height.
          minimum: 0
        valid_area_m2:
          type: number
          format: double
          description: Ground area of the cells with a height (m²).
        volume_above_base_m3:
          type:
          - number
          - 'null'
          format: double
          description: Σ max(h − base, 0) × cell area over the cells with a height (m³).
        volume_below_base_m3:
          type:
          - number
          - 'null'
          format: double
          description: Σ max(base − h, 0) × cell area (m³).
        zoom:
          type: integer
          format: int32
          description: Zoom of the tiles used.
          minimum: 0
    CompareRequest:
      type: object
      description: A request to compare a layer with a reference layer inside an area.
      required:
      - reference
      - geometry
      properties:
        geometry:
          $ref: '#/components/schemas/AreaGeometry'
        reference:
          type: string
          description: The layer whose heights are the reference (e.g. a LiDAR DSM's).
        within_m:
          type:
          - array
          - 'null'
          items:
            type: number
            format: double
          description: Tolerances (m) for the shares of cells within them; default 0.5, 1 and 2 m.
          maxItems: 16
          minItems: 1
        zoom:
          type:
          - integer
          - 'null'
          format: int32
          description: |-
            Zoom of the tiles whose pixels are the cells; default the finest both layers serve
            with at most 64 tiles over the area.
          maximum: 30
          minimum: 0
      additionalProperties: false
    Comparison:
      type: object
      description: How a DSM compares with the reference over a set of cells of the reference's grid.
      required:
      - reference_cells
      - dsm_cells
      - common_cells
      - valid_ratio
      - tolerances
      properties:
        common_cells:
          type: integer
          description: 'Cells where both have one: what the differences are computed on.'
          minimum: 0
        difference:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/DifferenceStats'
            description: '`None` without common cells.'
        dsm_cells:
          type: integer
          description: Cells where the DSM has a height.
          minimum: 0
        reference_cells:
          type: integer
          description: Cells where the reference has a height.
          minimum: 0
        tolerances:
          type: array
          items:
            $ref: '#/components/schemas/Tolerance'
        valid_ratio:
          type: number
          format: double
          description: '`dsm_cells / reference_cells`.'
    ContourCollection:
      type: object
      description: A GeoJSON FeatureCollection of contour lines, with what they were drawn from.
      required:
      - type
      - layer
      - heights
      - interval_m
      - offset_m
      - features
      properties:
        cell_size_m:
          type:
          - number
          - 'null'
          format: double
        features:
          type: array
          items:
            $ref: '#/components/schemas/ContourFeature'
        heights:
          $ref: '#/components/schemas/Heights'
        interval_m:
          type: number
          format: double
        layer:
          type: string
        offset_m:
          type: number
          format: double
        type:
          type: string
          description: Always `FeatureCollection`.
        zoom:
          type:
          - integer
          - 'null'
          format: int32
          description: |-
            Zoom of the tiles used, and the ground size of their cells at the box's centre (m);
            null when the box and the layer do not meet.
          minimum: 0
    ContourFeature:
      type: object
      required:
      - type
      - properties
      - geometry
      properties:
        geometry:
          $ref: '#/components/schemas/LineStringGeometry'
        properties:
          $ref: '#/components/schemas/ContourProperties'
        type:
          type: string
          description: Always `Feature`.
    ContourProperties:
      type: object
      required:
      - elev_m
      properties:
        elev_m:
          type: number
          format: double
          description: The line's height (m).
    DifferenceStats:
      type: object
      description: Statistics of the signed differences DSM − reference (m) over a set of cells.
      required:
      - mean_m
      - median_m
      - std_m
      - rmse_m
      - nmad_m
      - min_m
      - max_m
      - abs_median_m
      - abs_p90_m
      - abs_p95_m
      - abs_p99_m
      properties:
        abs_median_m:
          type: number
          format: double
        abs_p90_m:
          type: number
          format: double
        abs_p95_m:
          type: number
          format: double
        abs_p99_m:
          type: number
          format: double
        max_m:
          type: number
          format: double
        mean_m:
          type: number
          format: double
        median_m:
          type: number
          format: double
        min_m:
          type: number
          format: double
        nmad_m:
          type: number
          format: double
          description: 'Normalised median absolute deviation: a spread that outliers do not inflate.'
        rmse_m:
          type: number
          format: double
        std_m:
          type: number
          format: double
    EmptyTile:
      type: string
      description: What to answer for a tile with no data.
      enum:
      - '204'
      - tile
    GroundFilterSettings:
      type: object
      description: |-
        Ground filtering (SMRF, as PDAL's `filters.smrf`) for the `dtm` and `ndsm` products;
        every field optional, PDAL's defaults otherwise. In cities seen from satellites use
        `window_m` 40 and `slope` 0.05 (blocks merge into wide objects); keep the defaults in
        relief.
      properties:
        scalar:
          type:
          - number
          - 'null'
          format: double
          description: Widening of that tolerance per unit of terrain slope (m, default 1.25).
          maximum: 100
          minimum: 0
        slope:
          type:
          - number
          - 'null'
          format: double
          description: Terrain slope tolerated (rise over run, default 0.15).
          maximum: 10
          exclusiveMinimum: 0
        threshold_m:
          type:
          - number
          - 'null'
          format: double
          description: Height from the provisional terrain still ground (m, default 0.5).
          maximum: 100
          exclusiveMinimum: 0
        window_m:
          type:
          - number
          - 'null'
          format: double
          description: 'Largest window radius (m, default 18): over half the width of the widest object.'
          maximum: 1000
          exclusiveMinimum: 0
      additionalProperties: false
    Health:
      type: object
      required:
      - status
      - version
      properties:
        gdal:
          type:
          - string
          - 'null'
        libtorch:
          type:
          - string
          - 'null'
          description: Native libraries in use.
        proj:
          type:
          - string
          - 'null'
        status:
          type: string
          description: Always "ok" when the service answers.
        version:
          type: string
          description: dsmtiles version.
    Heights:
      type: string
      description: Where heights are measured from.
      enum:
      - ellipsoid
      - egm96
    JobFormat:
      type: string
      description: Output format of a job. Only Cloud-Optimised GeoTIFF for now.
      enum:
      - cog
    JobInfo:
      type: object
      description: A job's state and progress.
      required:
      - id
      - state
      - layer
      - crs
      - resolution_m
      - heights
      - product
      - width
      - height
      - tiles_done
      - tiles_total
      properties:
        crs:
          type: string
        dsm_url:
          type:
          - string
          - 'null'
          description: Where the result is, once succeeded.
        error:
          type:
          - string
          - 'null'
          description: Why the job failed.
        eta_s:
          type:
          - number
          - 'null'
          format: double
          description: Estimated seconds until done, once some tiles are done.
        height:
          type: integer
          format: int64
          minimum: 0
        heights:
          $ref: '#/components/schemas/Heights'
        id:
          type: string
        layer:
          type: string
        product:
          $ref: '#/components/schemas/JobProduct'
        resolution_m:
          type: number
          format: double
        state:
          $ref: '#/components/schemas/JobState'
        tiles_done:
          type: integer
          format: int64
          minimum: 0
        tiles_total:
          type: integer
          format: int64
          minimum: 0
        width:
          type: integer
          format: int64
          minimum: 0
    JobProduct:
      type: string
      description: |-
        What a job writes: the surface (DSM), the bare ground under its buildings and trees
        (DTM), their heights above that ground (nDSM = DSM − DTM), or the layer's images laid on
        its DSM (`ortho`: a true orthophoto, for layers computed from images).
      enum:
      - dsm
      - dtm
      - ndsm
      - ortho
    JobRequest:
      type: object
      description: A request for the DSM (or DTM, nDSM, orthophoto) of an area.
      required:
      - layer
      properties:
        bbox:
          type:
          - array
          - 'null'
          items:
            type: number
            format: double
          description: West, south, east, north (degrees). Exactly one of `bbox` and `geometry`.
          maxItems: 4
          minItems: 4
        crs:
          type:
          - string
          - 'null'
          description: |-
            Output CRS, e.g. "EPSG:32740" or "EPSG:4326" (any projected or geographic CRS PROJ
            knows); default the UTM zone of the AOI's centre.
        format:
          $ref: '#/components/schemas/JobFormat'
        geometry:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/AoiGeometry'
            description: A GeoJSON Polygon or MultiPolygon; pixels outside it are nodata.
        ground_filter:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/GroundFilterSettings'
            description: Ground filtering settings of the `dtm` and `ndsm` products.
        heights:
          $ref: '#/components/schemas/Heights'
          description: Heights above the ellipsoid (default) or the EGM96 geoid.
        layer:
          type: string
          description: Layer to take heights from.
        product:
          $ref: '#/components/schemas/JobProduct'
          description: |-
            `dsm` (default), `dtm`, `ndsm`, or `ortho` (the images of a layer computed from
            images, orthorectified onto its DSM: each cell from the most nadir image that sees
            it, NaN where none does; the image values as they are, whatever `heights` says).
        resolution_m:
          type:
          - number
          - 'null'
          format: double
          description: |-
            Output pixel size (m); default the layer's native GSD. In a geographic CRS the
            cells are square in degrees, this many metres along the meridian.
      additionalProperties: false
    JobState:
      type: string
      enum:
      - queued
      - running
      - succeeded
      - failed
      - cancelled
    LayerComparison:
      type: object
      description: The layer's heights against the reference's over the cells inside the area.
      required:
      - layer
      - reference
      - zoom
      - cell_size_m
      - cells
      - comparison
      properties:
        cell_size_m:
          type: number
          format: double
          description: Ground size of a cell at the area's centre (m).
        cells:
          type: integer
          description: Cells whose centre is inside the area and inside both layers.
          minimum: 0
        comparison:
          $ref: '#/components/schemas/Comparison'
          description: Differences layer − reference over those cells.
        layer:
          type: string
        reference:
          type: string
        zoom:
          type: integer
          format: int32
          description: Zoom of the tiles used.
          minimum: 0
    LayerInfo:
      type: object
      description: One served layer.
      required:
      - name
      - description
      - bounds
      - minzoom
      - min_compute_zoom
      - maxzoom
      - native_gsd_m
      - tilejson
      - gdal_wms
      - viewer
      - images
      properties:
        bounds:
          type: array
          items:
            type: number
            format: double
          description: West, south, east, north (degrees, WGS 84).
        description:
          type: string
        gdal_wms:
          type: string
          description: URL path of the layer's GDAL WMS service description (GDAL and QGIS without the plugin).
        height_max_m:
          type:
          - number
          - 'null'
          format: float
        height_min_m:
          type:
          - number
          - 'null'
          format: float
        image_display_range:
          type:
          - array
          - 'null'
          items:
            type: number
            format: float
          description: |-
            The image values that orthophoto tiles (`{z}/{x}/{y}.ortho.png`) show black and
            white (the 1st and 99th percentiles of the images'); absent without images.
        images:
          type: array
          items:
            type: string
          description: |-
            File names of the images the layer's heights are computed from (a job can lay them
            on its DSM: `"product": "ortho"`); empty for a layer read from a DSM raster.
        maxzoom:
          type: integer
          format: int32
          description: Zoom where 256 px tiles reach the source's ground sample distance.
          minimum: 0
        min_compute_zoom:
          type: integer
          format: int32
          description: |-
            Lowest zoom computed from the source directly; tiles from `minzoom` up to it are
            down-sampled from their children.
          minimum: 0
        minzoom:
          type: integer
          format: int32
          description: Lowest zoom served.
          minimum: 0
        name:
          type: string
        native_gsd_m:
          type: number
          format: double
        tilejson:
          type: string
          description: URL path of the layer's TileJSON.
        viewer:
          type: string
          description: URL path of the layer's map viewer (an HTML page).
    Legend:
      type: object
      description: |-
        The colour ramp of display tiles: colours at values, interpolated linearly between them,
        the first and last colours beyond them; as `gdaldem color-relief` reads a colour table.
      required:
      - title
      - unit
      - stops
      properties:
        stops:
          type: array
          items:
            $ref: '#/components/schemas/LegendStop'
          description: Values in increasing order with their colours.
        title:
          type: string
          description: What the values are, e.g. "slope".
        unit:
          type: string
          description: Their unit, e.g. "degree".
    LegendStop:
      type: object
      required:
      - value
      - colour
      properties:
        colour:
          type: string
          description: '"#rrggbb".'
        value:
          type: number
          format: double
    LineStringGeometry:
      type: object
      description: A line, the higher ground on its right; a closed line ends where it starts.
      required:
      - type
      - coordinates
      properties:
        coordinates:
          type: array
          items:
            type: array
            items:
              type: number
              format: double
          description: '`[longitude, latitude]` positions (degrees, 7 decimals: about 1 cm).'
        type:
          type: string
          description: Always `LineString`.
    PointElevation:
      type: object
      description: Elevation at one position.
      required:
      - lon
      - lat
      - height_m
      - heights
      - confidence
      properties:
        confidence:
          type: number
          format: float
          description: Confidence in [0, 1].
        height_m:
          type: number
          format: float
          description: Height (m, bilinear in the source DSM) above the ellipsoid, or the geoid.
        heights:
          $ref: '#/components/schemas/Heights'
          description: What `height_m` is measured from.
        lat:
          type: number
          format: double
        lon:
          type: number
          format: double
    Position:
      type: array
      items:
        type: number
      prefixItems:
      - type: number
        description: longitude (degrees)
        maximum: 180
        minimum: -180
      - type: number
        description: latitude (degrees), within Web Mercator's limit
        maximum: 85.05112877980659
        minimum: -85.05112877980659
      description: '[longitude, latitude] in degrees (WGS 84); an altitude is ignored'
      maxItems: 3
      minItems: 2
    Problem:
      type: object
      description: An RFC 9457 problem document.
      required:
      - type
      - title
      - status
      - detail
      properties:
        detail:
          type: string
          description: What went wrong with this request, naming the offending value.
        status:
          type: integer
          format: int32
          description: The HTTP status code.
          minimum: 0
        title:
          type: string
          description: Short summary of the problem type (the HTTP reason phrase for `about:blank`).
        type:
          type: string
          description: A URI naming the problem type; `about:blank` when the status says it all.
    Profile:
      type: object
      description: Heights along a line or at points.
      required:
      - layer
      - heights
      - valid
      - samples
      properties:
        heights:
          $ref: '#/components/schemas/Heights'
          description: What the samples' heights are measured from.
        layer:
          type: string
        length_m:
          type:
          - number
          - 'null'
          format: double
          description: Length of the line (m); absent for a MultiPoint.
        samples:
          type: array
          items:
            $ref: '#/components/schemas/ProfileSample'
        valid:
          type: integer
          description: Samples with a height.
          minimum: 0
    ProfileFormat:
      type: string
      description: How the samples come back.
      enum:
      - json
      - geojson
      - csv
    ProfileGeometry:
      oneOf:
      - type: object
        description: Sampled every `step_m` along each segment, vertices included.
        required:
        - coordinates
        - type
        properties:
          coordinates:
            type: array
            items:
              $ref: '#/components/schemas/Position'
            minItems: 2
          type:
            type: string
            enum:
            - LineString
      - type: object
        description: Sampled at each point.
        required:
        - coordinates
        - type
        properties:
          coordinates:
            type: array
            items:
              $ref: '#/components/schemas/Position'
            maxItems: 10000
            minItems: 1
          type:
            type: string
            enum:
            - MultiPoint
      description: Where to sample.
    ProfileRequest:
      type: object
      description: A request for heights along a line or at points.
      required:
      - geometry
      properties:
        format:
          $ref: '#/components/schemas/ProfileFormat'
        geometry:
          $ref: '#/components/schemas/ProfileGeometry'
        heights:
          $ref: '#/components/schemas/Heights'
          description: Heights above the ellipsoid (default, as the layer holds them) or the EGM96 geoid.
        step_m:
          type:
          - number
          - 'null'
          format: double
          description: |-
            Spacing of the samples along a LineString (m, at least 0.01); default the layer's
            native ground sample distance. Checked, but not used, for a MultiPoint.
          minimum: 0.01
      additionalProperties: false
    ProfileSample:
      type: object
      description: One sample.
      required:
      - lon
      - lat
      properties:
        confidence:
          type:
          - number
          - 'null'
          format: float
          description: Confidence in [0, 1]; null where there is no data.
        distance_m:
          type:
          - number
          - 'null'
          format: double
          description: Distance along the line from its first vertex (m); absent for a MultiPoint.
        height_m:
          type:
          - number
          - 'null'
          format: float
          description: Height as the layer's point queries give it (m, bilinear); null where there is no data.
        lat:
          type: number
          format: double
        lon:
          type: number
          format: double
    StatisticsRequest:
      type: object
      description: A request for the statistics of the heights inside an area.
      required:
      - geometry
      properties:
        base_m:
          type:
          - number
          - 'null'
          format: double
          description: 'Volumes above and below this height (m): a stockpile''s or a pit''s base.'
        geometry:
          $ref: '#/components/schemas/AreaGeometry'
        heights:
          $ref: '#/components/schemas/Heights'
          description: Heights above the ellipsoid (default, as the layer holds them) or the EGM96 geoid.
        zoom:
          type:
          - integer
          - 'null'
          format: int32
          description: |-
            Zoom of the tiles whose pixels are the cells; default the finest with at most 64
            tiles over the area.
          maximum: 30
          minimum: 0
      additionalProperties: false
    TileJson:
      type: object
      description: TileJSON 3.0.0 document of a layer.
      required:
      - tilejson
      - name
      - description
      - scheme
      - tiles
      - minzoom
      - maxzoom
      - bounds
      - center
      properties:
        bounds:
          type: array
          items:
            type: number
            format: double
          description: West, south, east, north (degrees).
        center:
          type: array
          items:
            type: number
            format: double
          description: Longitude, latitude, zoom.
        description:
          type: string
        encoding:
          type:
          - string
          - 'null'
          description: '"mapbox" (Terrain-RGB) or "terrarium" for PNG tiles; absent for GeoTIFF.'
        legend:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/Legend'
            description: 'What the colours of display tiles (slope) mean: a legend.'
        maxzoom:
          type: integer
          format: int32
          minimum: 0
        minzoom:
          type: integer
          format: int32
          minimum: 0
        name:
          type: string
        scheme:
          type: string
        tilejson:
          type: string
          description: Always "3.0.0".
        tiles:
          type: array
          items:
            type: string
        vector_layers:
          type:
          - array
          - 'null'
          items:
            $ref: '#/components/schemas/VectorLayer'
          description: The layers of vector tiles (contours).
    TileJsonFormat:
      type: string
      description: Tile encoding a TileJSON points at.
      enum:
      - png
      - terrarium
      - tif
      - hillshade
      - slope
      - confidence
      - contours
      - ortho
    Tolerance:
      type: object
      description: The share of cells whose |difference| is below `within_m`.
      required:
      - within_m
      - share_of_common
      - share_of_reference
      properties:
        share_of_common:
          type: number
          format: double
          description: Of the cells where both have a height.
        share_of_reference:
          type: number
          format: double
          description: |-
            Of the reference's cells (the DSM's completeness at this tolerance: a cell the DSM
            leaves empty counts as a miss).
        within_m:
          type: number
          format: double
    VectorLayer:
      type: object
      description: A layer of vector tiles, as TileJSON 3.0.0 describes it.
      required:
      - id
      - description
      - fields
      - minzoom
      - maxzoom
      properties:
        description:
          type: string
        fields:
          type: object
          description: Each attribute's name and type ("Number", "Boolean").
          additionalProperties:
            type: string
          propertyNames:
            type: string
        id:
          type: string
        maxzoom:
          type: integer
          format: int32
          minimum: 0
        minzoom:
          type: integer
          format: int32
          minimum: 0

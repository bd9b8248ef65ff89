openapi: 3.1.0
info:
  title: dsmtiles
  description: Digital Surface Models from satellite stereo, computed lazily per tile.
  license:
    name: MIT OR Apache-2.0
    identifier: MIT OR Apache-2.0
  version: 0.1.0
paths:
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
components:
  schemas:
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

openapi: 3.1.0
info:
  title: RSSI road positioning centre
  description: |
    Locates slow road vehicles from the Wi-Fi probe RSSI heard by roadside APs (the method of
    CN109375168A). Keeps the road registry, recalibrates the path-loss exponent λ per subgrid
    on a timer, and serves fixes and their history.

    Authentication: `Authorization: Bearer <token>` or `?token=<token>`. Write endpoints need
    a write token whenever any token is configured; reads need a read or write token whenever
    a read token is configured. Errors are `{"detail": "..."}`.
  version: 0.1.0
paths:
  /v1/roads:
    get:
      tags:
      - registry
      summary: List Roads
      description: Every road, by id.
      operationId: list_roads
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                items:
                  $ref: '#/components/schemas/RoadOut'
                type: array
                title: Response List Roads
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
      security:
      - bearer: []
      - token: []
    post:
      tags:
      - registry
      summary: Create Road
      description: Register a road (409 if its id is taken).
      operationId: create_road
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RoadCreate'
        required: true
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RoadOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
      security:
      - bearer: []
      - token: []
  /v1/roads/{road_id}:
    get:
      tags:
      - registry
      summary: Get Road
      description: One road.
      operationId: get_road
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The road's id.
          title: Road Id
        description: The road's id.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RoadOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    patch:
      tags:
      - registry
      summary: Update Road
      description: Change a road's name, origin or heading.
      operationId: update_road
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The road's id.
          title: Road Id
        description: The road's id.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RoadUpdate'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RoadOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    delete:
      tags:
      - registry
      summary: Delete Road
      description: Delete a road; 409 while it has APs or subgrids, unless ``cascade`` is set.
      operationId: delete_road
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The road's id.
          title: Road Id
        description: The road's id.
      - name: cascade
        in: query
        required: false
        schema:
          type: boolean
          description: Also delete the road's APs and subgrids (and their calibrations).
          default: false
          title: Cascade
        description: Also delete the road's APs and subgrids (and their calibrations).
      responses:
        '204':
          description: Successful Response
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/roads/{road_id}/layout:
    post:
      tags:
      - registry
      summary: Generate Road Layout
      description: |-
        Generate a road's APs and subgrids from spacing, count and width (see the body).

        409 when the road already has APs or subgrids (unless ``replace``), or when a
        generated id or MAC is taken by another road.
      operationId: generate_road_layout
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The road's id.
          title: Road Id
        description: The road's id.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/LayoutRequest'
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LayoutOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/aps:
    get:
      tags:
      - registry
      summary: List Aps
      description: Every AP (of one road), by road and id.
      operationId: list_aps
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          - type: 'null'
          description: Only those of this road.
          title: Road Id
        description: Only those of this road.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/APOut'
                title: Response List Aps
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    post:
      tags:
      - registry
      summary: Create Ap
      description: Register an AP (409 if its id or MAC is taken).
      operationId: create_ap
      security:
      - bearer: []
      - token: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/APCreate'
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/APOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/aps/{ap_id}:
    get:
      tags:
      - registry
      summary: Get Ap
      description: One AP.
      operationId: get_ap
      security:
      - bearer: []
      - token: []
      parameters:
      - name: ap_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The AP's id.
          title: Ap Id
        description: The AP's id.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/APOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    patch:
      tags:
      - registry
      summary: Update Ap
      description: 'Change an AP: a new MAC, another road, or a new position (a moved AP).'
      operationId: update_ap
      security:
      - bearer: []
      - token: []
      parameters:
      - name: ap_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The AP's id.
          title: Ap Id
        description: The AP's id.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/APUpdate'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/APOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    delete:
      tags:
      - registry
      summary: Delete Ap
      description: Delete an AP; 409 while a subgrid uses it.
      operationId: delete_ap
      security:
      - bearer: []
      - token: []
      parameters:
      - name: ap_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The AP's id.
          title: Ap Id
        description: The AP's id.
      responses:
        '204':
          description: Successful Response
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/subgrids:
    get:
      tags:
      - registry
      summary: List Subgrids
      description: Every subgrid (of one road), in road order.
      operationId: list_subgrids
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          - type: 'null'
          description: Only those of this road.
          title: Road Id
        description: Only those of this road.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/SubgridOut'
                title: Response List Subgrids
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    post:
      tags:
      - registry
      summary: Create Subgrid
      description: Register a subgrid of four registered APs of one road (422 for a bad quadrilateral).
      operationId: create_subgrid
      security:
      - bearer: []
      - token: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SubgridCreate'
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SubgridOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/subgrids/{subgrid_id}:
    get:
      tags:
      - registry
      summary: Get Subgrid
      description: One subgrid, with the λ stored and the λ in force.
      operationId: get_subgrid
      security:
      - bearer: []
      - token: []
      parameters:
      - name: subgrid_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The subgrid's id.
          title: Subgrid Id
        description: The subgrid's id.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SubgridOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    patch:
      tags:
      - registry
      summary: Update Subgrid
      description: Change a subgrid; a new λ0 clears the stored λ, so calibration restarts from it.
      operationId: update_subgrid
      security:
      - bearer: []
      - token: []
      parameters:
      - name: subgrid_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The subgrid's id.
          title: Subgrid Id
        description: The subgrid's id.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SubgridUpdate'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SubgridOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
    delete:
      tags:
      - registry
      summary: Delete Subgrid
      description: Delete a subgrid and its calibration history.
      operationId: delete_subgrid
      security:
      - bearer: []
      - token: []
      parameters:
      - name: subgrid_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The subgrid's id.
          title: Subgrid Id
        description: The subgrid's id.
      responses:
        '204':
          description: Successful Response
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/site:
    get:
      tags:
      - site
      summary: Get Site
      description: 'The site''s WGS84 anchor (null: fixes carry no latitude and longitude).'
      operationId: get_site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SiteBody'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
      security:
      - bearer: []
      - token: []
    put:
      tags:
      - site
      summary: Put Site
      description: |-
        Anchor the site frame (or, with ``anchor: null``, stop geo-referencing it).

        Registered positions stay where they are in metres: the whole frame moves with its
        anchor. Fixes from now on carry ``lat``, ``lon`` from the new anchor.
      operationId: put_site
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SiteBody'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SiteBody'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
      security:
      - bearer: []
      - token: []
  /v1/roads/{road_id}/survey:
    post:
      tags:
      - registry
      summary: Import Road Survey
      description: |-
        Register a surveyed road in one call: the road (created, or its frame updated), its
        APs with their ids, MACs and positions (x, y or lat, lon), and its subgrids.

        409 when the road already has APs or subgrids (unless ``replace``), or when an AP id,
        MAC or subgrid id is another road's; 422 for duplicates within the survey, a subgrid
        naming an AP the survey lacks, lat/lon without a site anchor, and anything the
        registry's own checks refuse (e.g. a subgrid whose four APs do not make one).
      operationId: import_road_survey
      security:
      - bearer: []
      - token: []
      parameters:
      - name: road_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The road's id.
          title: Road Id
        description: The road's id.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SurveyBody'
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LayoutOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/vehicles.geojson:
    get:
      tags:
      - vehicles
      summary: List Vehicles Geojson
      description: |-
        The latest position of every vehicle seen recently, as a GeoJSON FeatureCollection
        (RFC 7946) that QGIS and geojson.io open as it is: one Point per vehicle at the
        tracker's estimate when tracking is on, else at the fix; vehicles whose latest fix is
        unresolved are left out. 409 when the site has no WGS84 anchor (``PUT /v1/site``).
      operationId: list_vehicles_geojson
      security:
      - bearer: []
      - token: []
      parameters:
      - name: within_s
        in: query
        required: false
        schema:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          description: 'Seen in the last this many seconds (default: the centre''s setting).'
          title: Within S
        description: 'Seen in the last this many seconds (default: the centre''s setting).'
      - name: road_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          - type: 'null'
          description: Only vehicles on this road.
          title: Road Id
        description: Only vehicles on this road.
      responses:
        '200':
          description: Successful Response
          content:
            application/geo+json:
              schema:
                $ref: '#/components/schemas/VehicleCollection'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/subgrids/{subgrid_id}/calibrations:
    get:
      tags:
      - calibration
      summary: List Calibrations
      description: A subgrid's calibration attempts, accepted or not, newest first.
      operationId: list_calibrations
      security:
      - bearer: []
      - token: []
      parameters:
      - name: subgrid_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The subgrid's id.
          title: Subgrid Id
        description: The subgrid's id.
      - name: from
        in: query
        required: false
        schema:
          anyOf:
          - type: number
          - type: 'null'
          description: From this time (s since the epoch).
          title: From
        description: From this time (s since the epoch).
      - name: to
        in: query
        required: false
        schema:
          anyOf:
          - type: number
          - type: 'null'
          description: Up to this time (s since the epoch).
          title: To
        description: Up to this time (s since the epoch).
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          maximum: 10000
          minimum: 1
          description: At most this many.
          default: 100
          title: Limit
        description: At most this many.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CalibrationList'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/subgrids/{subgrid_id}/calibrate:
    post:
      tags:
      - calibration
      summary: Calibrate Subgrid
      description: |-
        Calibrate a subgrid now from the AP-to-AP samples of the calibration window.

        The attempt is stored whether it is accepted or not; an accepted λ is in force at once.
        409 when the subgrid is registered but on a road this centre does not position.
      operationId: calibrate_subgrid
      security:
      - bearer: []
      - token: []
      parameters:
      - name: subgrid_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          description: The subgrid's id.
          title: Subgrid Id
        description: The subgrid's id.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CalibrationOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '409':
          description: Conflicts with what is registered.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/vehicles:
    get:
      tags:
      - vehicles
      summary: List Vehicles
      description: |-
        The latest fix of every vehicle seen recently, by MAC, and which of them are stale
        (no AP has heard them for ``stale_after_s``).
      operationId: list_vehicles
      security:
      - bearer: []
      - token: []
      parameters:
      - name: within_s
        in: query
        required: false
        schema:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          description: 'Seen in the last this many seconds (default: the centre''s setting).'
          title: Within S
        description: 'Seen in the last this many seconds (default: the centre''s setting).'
      - name: road_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          - type: 'null'
          description: Only vehicles on this road.
          title: Road Id
        description: Only vehicles on this road.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/VehicleList'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/vehicles/{mac}:
    get:
      tags:
      - vehicles
      summary: Get Vehicle
      description: 'A vehicle''s latest fix: the live one, else the newest in the history.'
      operationId: get_vehicle
      security:
      - bearer: []
      - token: []
      parameters:
      - name: mac
        in: path
        required: true
        schema:
          type: string
          maxLength: 32
          description: Vehicle MAC (or pseudonym), any common notation.
          title: Mac
        description: Vehicle MAC (or pseudonym), any common notation.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FixOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '404':
          description: No such id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/vehicles/{mac}/track:
    get:
      tags:
      - vehicles
      summary: Get Vehicle Track
      description: |-
        A vehicle's fixes from the history, oldest first (history trails the live stream by
        up to the history flush interval); recovered windows are marked ``recovered``.
      operationId: get_vehicle_track
      security:
      - bearer: []
      - token: []
      parameters:
      - name: mac
        in: path
        required: true
        schema:
          type: string
          maxLength: 32
          description: Vehicle MAC (or pseudonym), any common notation.
          title: Mac
        description: Vehicle MAC (or pseudonym), any common notation.
      - name: from
        in: query
        required: false
        schema:
          anyOf:
          - type: number
          - type: 'null'
          description: From this time (s since the epoch).
          title: From
        description: From this time (s since the epoch).
      - name: to
        in: query
        required: false
        schema:
          anyOf:
          - type: number
          - type: 'null'
          description: Up to this time (s since the epoch).
          title: To
        description: Up to this time (s since the epoch).
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          maximum: 10000
          minimum: 1
          description: At most this many fixes.
          default: 1000
          title: Limit
        description: At most this many fixes.
      - name: method
        in: query
        required: false
        schema:
          anyOf:
          - $ref: '#/components/schemas/Method'
          - type: 'null'
          description: 'The fixes of this method (default: the one the centre serves). Windows recovered
            after a restart have no tracker fix: a tracker centre''s default track shows their bayes fixes
            in its place.'
          title: Method
        description: 'The fixes of this method (default: the one the centre serves). Windows recovered
          after a restart have no tracker fix: a tracker centre''s default track shows their bayes fixes
          in its place.'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrackOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: The database is unavailable.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
  /v1/observations:
    post:
      tags:
      - ingest
      summary: Post Observations
      description: |-
        Ingest one observation batch, for agents that cannot run zenoh.

        Needs a write token when tokens are configured; a token bound to AP ids (an agent's)
        may post batches of those APs only: another AP's batch gets 403 (and is counted as
        ``ap_not_allowed``). 422 when the batch is unusable as a whole (bad JSON or schema,
        an unknown AP) or none of its observations is valid; otherwise 200 with the rejects
        counted by cause (the good observations are kept). A batch seen before gets 200 with
        ``duplicate``.
      operationId: post_observations
      requestBody:
        description: One observation batch in the wire schema (ap_agent/wire.py), validated exactly as
          on zenoh.
        content:
          application/json:
            schema:
              properties:
                v:
                  type: integer
                  const: 1
                  title: V
                  description: Schema version.
                  default: 1
                ap_id:
                  type: string
                  pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
                  title: Ap Id
                  description: The AP that heard these.
                boot:
                  type: integer
                  minimum: 0.0
                  title: Boot
                  description: 'Id of this run of the agent: its start time in ns.'
                seq:
                  type: integer
                  minimum: 0.0
                  title: Seq
                  description: Batch counter, 0 at each boot.
                sent_at:
                  type: number
                  title: Sent At
                  description: Publication time, seconds since the epoch.
                obs:
                  items:
                    properties:
                      mac:
                        type: string
                        pattern: ^(?:[0-9A-Fa-f]{2}(?::[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{2}(?:-[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{12})$
                        title: Mac
                        description: 'Transmitter MAC: colon, dash or bare hex; lower-case colon form
                          after.'
                      rssi:
                        type: number
                        maximum: 0.0
                        minimum: -120.0
                        title: Rssi
                        description: Signal strength, dBm, finite, in [-120, 0].
                      ts:
                        type: number
                        title: Ts
                        description: AP capture time, seconds since the epoch.
                    additionalProperties: false
                    type: object
                    required:
                    - mac
                    - rssi
                    - ts
                    title: Observation
                    description: 'One frame heard: transmitter MAC, signal strength and the AP''s capture
                      time.'
                  type: array
                  title: Obs
                  description: The observations, any order.
              additionalProperties: false
              type: object
              required:
              - ap_id
              - boot
              - seq
              - sent_at
              - obs
              title: ObservationBatch
              description: What one agent heard in one batch period (docs/architecture.md).
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/IngestOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '403':
          description: The token may not do this (a read token on a write endpoint).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '413':
          description: Request body too large.
          content:
            text/plain:
              schema:
                type: string
        '422':
          description: Invalid input; the detail names the field.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
      security:
      - bearer: []
      - token: []
  /v1/health:
    get:
      tags:
      - health
      summary: Get Health
      description: |-
        Database reachability, engine lag, ingest, calibration and history counters.

        200 when the database answers and windows close on time, else 503 with the same body.
      operationId: get_health
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthOut'
        '401':
          description: Missing or invalid API token.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorOut'
        '503':
          description: 'Degraded: the same body, status degraded.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthOut'
      security:
      - bearer: []
      - token: []
components:
  schemas:
    APCreate:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        mac:
          type: string
          pattern: ^(?:[0-9A-Fa-f]{2}(?::[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{2}(?:-[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{12})$
          title: Mac
          description: 'MAC address: colon, dash or bare hex; served in lower-case colon form.'
          examples:
          - 0a:1b:9e:4c:00:03
        road_id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Road Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        x:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: X
          description: Site-frame coordinate (m).
        y:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: Y
          description: Site-frame coordinate (m).
      additionalProperties: false
      type: object
      required:
      - id
      - mac
      - road_id
      - x
      - y
      title: APCreate
      description: An access point at its surveyed position.
    APOut:
      properties:
        id:
          type: string
          title: Id
        mac:
          type: string
          title: Mac
        road_id:
          type: string
          title: Road Id
        x:
          type: number
          title: X
        y:
          type: number
          title: Y
        online:
          type: boolean
          title: Online
          description: Its agent holds a zenoh liveliness token now.
          default: false
      type: object
      required:
      - id
      - mac
      - road_id
      - x
      - y
      title: APOut
    APReadingOut:
      properties:
        ap_id:
          type: string
          title: Ap Id
          description: The AP.
        rssi:
          type: number
          title: Rssi
          description: Filtered RSSI of the window (dBm).
        distance:
          type: number
          title: Distance
          description: Ranged distance (m).
        samples:
          type: integer
          title: Samples
          description: Samples of the AP in the window.
      type: object
      required:
      - ap_id
      - rssi
      - distance
      - samples
      title: APReadingOut
      description: One AP's reading of the window.
    APUpdate:
      properties:
        mac:
          type: string
          pattern: ^(?:[0-9A-Fa-f]{2}(?::[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{2}(?:-[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{12})$
          title: Mac
          description: 'MAC address: colon, dash or bare hex; served in lower-case colon form.'
          examples:
          - 0a:1b:9e:4c:00:03
        road_id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Road Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        x:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: X
          description: Site-frame coordinate (m).
        y:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: Y
          description: Site-frame coordinate (m).
      additionalProperties: false
      type: object
      title: APUpdate
      description: 'Fields to change (a moved AP: new ``x``, ``y``); absent fields keep their value.'
    AgentsHealth:
      properties:
        registered:
          type: integer
          title: Registered
          description: APs in the registry.
        owned:
          type: integer
          title: Owned
          description: APs on the roads this centre positions.
        online:
          type: integer
          title: Online
          description: APs whose agent is online (liveliness).
        owned_online:
          type: integer
          title: Owned Online
          description: Owned APs online.
      type: object
      required:
      - registered
      - owned
      - online
      - owned_online
      title: AgentsHealth
    Anchor:
      properties:
        lat:
          type: number
          exclusiveMaximum: 90.0
          exclusiveMinimum: -90.0
          title: Lat
          description: Latitude (°), a pole excluded.
        lon:
          type: number
          maximum: 180.0
          minimum: -180.0
          title: Lon
          description: WGS84 longitude (°).
        alt_m:
          type: number
          maximum: 10000.0
          minimum: -1000.0
          title: Alt M
          description: Ellipsoidal height of the origin (m).
          default: 0.0
      additionalProperties: false
      type: object
      required:
      - lat
      - lon
      title: Anchor
      description: The WGS84 position of the site frame's origin.
    CalibrationHealth:
      properties:
        accepted:
          type: integer
          title: Accepted
        rejected:
          type: integer
          title: Rejected
        persisted:
          type: integer
          title: Persisted
        pending:
          type: integer
          title: Pending
        dropped:
          type: integer
          title: Dropped
      type: object
      required:
      - accepted
      - rejected
      - persisted
      - pending
      - dropped
      title: CalibrationHealth
    CalibrationList:
      properties:
        subgrid_id:
          type: string
          title: Subgrid Id
        calibrations:
          items:
            $ref: '#/components/schemas/CalibrationOut'
          type: array
          title: Calibrations
          description: Newest first.
      type: object
      required:
      - subgrid_id
      - calibrations
      title: CalibrationList
    CalibrationOut:
      properties:
        id:
          type: integer
          title: Id
        subgrid_id:
          type: string
          title: Subgrid Id
        at:
          type: number
          title: At
          description: When (s since the epoch).
        trigger:
          type: string
          enum:
          - timer
          - manual
          title: Trigger
          description: What started it.
        accepted:
          type: boolean
          title: Accepted
        lambda:
          anyOf:
          - type: number
          - type: 'null'
          title: Lambda
          description: 'λ computed (null: no peer qualified).'
        lambda_in_force:
          type: number
          title: Lambda In Force
          description: λ ranging uses after the attempt.
        a_dbm:
          type: number
          title: A Dbm
        reference:
          type: string
          title: Reference
        reason:
          anyOf:
          - type: string
          - type: 'null'
          title: Reason
          description: Why it was rejected.
        peers:
          additionalProperties:
            $ref: '#/components/schemas/PeerOut'
          type: object
          title: Peers
      type: object
      required:
      - id
      - subgrid_id
      - at
      - trigger
      - accepted
      - lambda
      - lambda_in_force
      - a_dbm
      - reference
      - reason
      - peers
      title: CalibrationOut
      description: One calibration attempt, accepted or not.
    DatabaseHealth:
      properties:
        ok:
          type: boolean
          title: Ok
        backend:
          type: string
          title: Backend
        latency_ms:
          anyOf:
          - type: number
          - type: 'null'
          title: Latency Ms
        error:
          anyOf:
          - type: string
          - type: 'null'
          title: Error
      type: object
      required:
      - ok
      - backend
      - latency_ms
      - error
      title: DatabaseHealth
    EngineHealth:
      properties:
        ok:
          type: boolean
          title: Ok
        lag_s:
          type: number
          title: Lag S
          description: Time since windows were last closed (s).
        method:
          type: string
          title: Method
        open_windows:
          type: integer
          title: Open Windows
        tracks:
          type: integer
          title: Tracks
        roads:
          type: integer
          title: Roads
        aps:
          type: integer
          title: Aps
        subgrids:
          type: integer
          title: Subgrids
        windows_closed:
          type: integer
          title: Windows Closed
        vehicles:
          type: integer
          title: Vehicles
          description: Vehicles kept (admitted) now.
          default: 0
        vehicles_evicted:
          type: integer
          title: Vehicles Evicted
          description: Vehicles evicted to make room under max_vehicles.
          default: 0
        predictions_dropped:
          type: integer
          title: Predictions Dropped
          description: Predictions not made beyond max_predictions_per_window.
          default: 0
        windows_recovered:
          type: integer
          title: Windows Recovered
          description: Windows from before a restart positioned afterwards.
          default: 0
      type: object
      required:
      - ok
      - lag_s
      - method
      - open_windows
      - tracks
      - roads
      - aps
      - subgrids
      - windows_closed
      title: EngineHealth
    ErrorOut:
      properties:
        detail:
          type: string
          title: Detail
      type: object
      required:
      - detail
      title: ErrorOut
      description: 'Every error: what went wrong, naming the field where one is at fault.'
    FilteredOut:
      properties:
        x:
          type: number
          title: X
          description: Site x (m).
        y:
          type: number
          title: Y
          description: Site y (m).
        s:
          type: number
          title: S
          description: Along the road from its origin (m).
        t:
          type: number
          title: T
          description: Left of the road's heading (m).
        speed:
          type: number
          title: Speed
          description: m/s along the road, never negative.
        heading:
          type: number
          title: Heading
          description: 'Direction of travel: radians, counter-clockwise from site +x (the road''s heading,
            or that plus π while the vehicle drives against it).'
        cov:
          items:
            items:
              type: number
            type: array
          type: array
          title: Cov
          description: 2×2 site-frame covariance (m²).
        std_m:
          type: number
          title: Std M
          description: sqrt(trace(cov)/2) (m).
        predicted:
          type: boolean
          title: Predicted
          description: No AP heard the vehicle.
        lat:
          anyOf:
          - type: number
          - type: 'null'
          title: Lat
          description: WGS84 latitude (degrees).
        lon:
          anyOf:
          - type: number
          - type: 'null'
          title: Lon
          description: WGS84 longitude (degrees).
      type: object
      required:
      - x
      - y
      - s
      - t
      - speed
      - heading
      - cov
      - std_m
      - predicted
      title: FilteredOut
      description: The tracker's estimate for the fix's window (when tracking is on).
    FixOut:
      properties:
        mac:
          type: string
          title: Mac
          description: Vehicle MAC, or its pseudonym.
        ts:
          type: number
          title: Ts
          description: Mean capture time of the window (s).
        x:
          anyOf:
          - type: number
          - type: 'null'
          title: X
          description: Site x (m); null when unresolved.
        y:
          anyOf:
          - type: number
          - type: 'null'
          title: Y
          description: Site y (m); null when unresolved.
        lat:
          anyOf:
          - type: number
          - type: 'null'
          title: Lat
          description: WGS84 latitude of x, y (degrees); null when unresolved or the site has no anchor.
        lon:
          anyOf:
          - type: number
          - type: 'null'
          title: Lon
          description: WGS84 longitude of x, y (degrees); null when unresolved or the site has no anchor.
        road_id:
          type: string
          title: Road Id
          description: The road.
        subgrid_id:
          type: string
          title: Subgrid Id
          description: The chosen subgrid.
        s:
          anyOf:
          - type: number
          - type: 'null'
          title: S
          description: Along the road from its origin (m).
        t:
          anyOf:
          - type: number
          - type: 'null'
          title: T
          description: Left of the road's heading (m).
        k:
          type: integer
          title: K
          description: APs of the subgrid that heard the vehicle.
        case:
          type: string
          title: Case
          description: Fusion case, e.g. k4, k3_s0, k2_opp_intersect.
        method:
          type: string
          title: Method
          description: How the window became a position.
        aps:
          additionalProperties:
            $ref: '#/components/schemas/APReadingOut'
          type: object
          title: Aps
          description: Readings by label A-D.
        lambda:
          type: number
          title: Lambda
          description: λ used.
        A:
          type: number
          title: A
          description: A used (dBm).
        filtered:
          anyOf:
          - $ref: '#/components/schemas/FilteredOut'
          - type: 'null'
          description: The tracker's estimate; null without tracking.
        window:
          anyOf:
          - type: integer
          - type: 'null'
          title: Window
          description: 'Index of the window, floor(ts / window length): with mac and method, the fix''s
            key.'
        cov:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: Cov
          description: The fix's own 2×2 site-frame covariance (m²), for methods that have one (bayes).
        std_m:
          anyOf:
          - type: number
          - type: 'null'
          title: Std M
          description: sqrt(trace(cov)/2) (m), with cov.
        recovered:
          type: boolean
          title: Recovered
          description: A window from before the centre started, positioned afterwards from resent batches.
          default: false
      type: object
      required:
      - mac
      - ts
      - x
      - y
      - road_id
      - subgrid_id
      - s
      - t
      - k
      - case
      - method
      - aps
      - lambda
      - A
      title: FixOut
      description: One fix; x, y, s, t are null when unresolved.
    HealthOut:
      properties:
        status:
          type: string
          enum:
          - ok
          - degraded
          title: Status
          description: 'ok (HTTP 200): the database answers, windows close on time and history is being
            written; else degraded (HTTP 503).'
        reasons:
          items:
            type: string
          type: array
          title: Reasons
          description: Why the status is degraded, one line each; empty when ok.
          default: []
        time:
          type: number
          title: Time
        uptime_s:
          type: number
          title: Uptime S
        database:
          $ref: '#/components/schemas/DatabaseHealth'
        engine:
          $ref: '#/components/schemas/EngineHealth'
        ingest:
          $ref: '#/components/schemas/IngestHealth'
        calibrations:
          $ref: '#/components/schemas/CalibrationHealth'
        history:
          $ref: '#/components/schemas/HistoryHealth'
        aps_online:
          items:
            type: string
          type: array
          title: Aps Online
          description: Ids of the APs whose agent is online, sorted.
        agents:
          $ref: '#/components/schemas/AgentsHealth'
        zenoh:
          $ref: '#/components/schemas/ZenohHealth'
        websocket:
          $ref: '#/components/schemas/WebSocketHealth'
      type: object
      required:
      - status
      - time
      - uptime_s
      - database
      - engine
      - ingest
      - calibrations
      - history
      - aps_online
      - agents
      - zenoh
      - websocket
      title: HealthOut
    HistoryHealth:
      properties:
        buffered:
          type: integer
          title: Buffered
        capacity:
          type: integer
          title: Capacity
        written:
          type: integer
          title: Written
        dropped:
          type: integer
          title: Dropped
        refused:
          type: integer
          title: Refused
          description: Rows the database refused (bad data), dropped.
        failing:
          type: boolean
          title: Failing
        error:
          anyOf:
          - type: string
          - type: 'null'
          title: Error
      type: object
      required:
      - buffered
      - capacity
      - written
      - dropped
      - refused
      - failing
      - error
      title: HistoryHealth
    IngestHealth:
      properties:
        batches:
          type: integer
          title: Batches
        observations:
          type: integer
          title: Observations
        rejected:
          additionalProperties:
            type: integer
          type: object
          title: Rejected
          description: 'Rejects by cause: batches for batch causes, else observations.'
        sequence_gaps:
          type: integer
          title: Sequence Gaps
          description: Batches found missing (seq jumps).
        sequence_recovered:
          type: integer
          title: Sequence Recovered
          description: Missing batches that came later.
        sequence_duplicates:
          type: integer
          title: Sequence Duplicates
          description: Batches received again.
          default: 0
      type: object
      required:
      - batches
      - observations
      - rejected
      - sequence_gaps
      - sequence_recovered
      title: IngestHealth
    IngestOut:
      properties:
        ap_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Ap Id
        accepted:
          type: integer
          title: Accepted
          description: Observations the engine took.
        rejected:
          additionalProperties:
            type: integer
          type: object
          title: Rejected
          description: Rejected observations by cause.
        duplicate:
          type: boolean
          title: Duplicate
          description: The batch had been received before.
        errors:
          items:
            type: string
          type: array
          title: Errors
          description: Why observations were rejected (first 20).
      type: object
      required:
      - ap_id
      - accepted
      - rejected
      - duplicate
      - errors
      title: IngestOut
      description: What became of a posted batch.
    LayoutOut:
      properties:
        road:
          $ref: '#/components/schemas/RoadOut'
        aps:
          items:
            $ref: '#/components/schemas/APOut'
          type: array
          title: Aps
        subgrids:
          items:
            $ref: '#/components/schemas/SubgridOut'
          type: array
          title: Subgrids
      type: object
      required:
      - road
      - aps
      - subgrids
      title: LayoutOut
    LayoutRequest:
      properties:
        spacing_m:
          type: number
          maximum: 10000.0
          exclusiveMinimum: 0.0
          title: Spacing M
          description: AP spacing (m).
        count:
          type: integer
          maximum: 10000.0
          minimum: 2.0
          title: Count
          description: APs per line.
        width_m:
          type: number
          maximum: 1000.0
          minimum: -1000.0
          title: Width M
          description: 'Distance from the first line to the second (m): positive to the left of the heading,
            negative to the right; not 0.'
        a_dbm:
          type: number
          maximum: 20.0
          minimum: -120.0
          title: A Dbm
          description: 'A: RSSI at 1 m (dBm).'
          examples:
          - -40.0
        lambda0:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lambda0
          description: 'λ0: configured path-loss exponent, used until a calibration is accepted.'
          examples:
          - 2.7
        reference:
          type: string
          enum:
          - A
          - B
          - C
          - D
          title: Reference
          description: Label of the calibration's reference AP.
          default: A
        mac_prefix:
          anyOf:
          - type: string
            pattern: ^[0-9A-Fa-f]{2}(:[0-9A-Fa-f]{2}){2}$
          - type: 'null'
          title: Mac Prefix
          description: First three octets of every AP MAC (colon form).
        line_names:
          prefixItems:
          - type: string
            pattern: ^[A-Za-z]$
          - type: string
            pattern: ^[A-Za-z]$
          type: array
          maxItems: 2
          minItems: 2
          title: Line Names
          description: 'One letter per line: the A/B line first.'
          default:
          - L
          - R
        ap_id_template:
          type: string
          maxLength: 100
          title: Ap Id Template
          description: Id of AP n of a line.
          default: '{road}-{line}-{n:03d}'
        subgrid_id_template:
          type: string
          maxLength: 100
          title: Subgrid Id Template
          description: Id of subgrid n.
          default: '{road}-S-{n:03d}'
        replace:
          type: boolean
          title: Replace
          description: Delete the road's APs and subgrids (and their calibrations) first; without it a
            road that has any gets 409.
          default: false
      additionalProperties: false
      type: object
      required:
      - spacing_m
      - count
      - width_m
      - a_dbm
      - lambda0
      title: LayoutRequest
      description: |-
        A road's regular layout: ``count`` APs on each of two parallel lines, ``spacing_m``
        apart, from the road's origin along its heading, and the ``count − 1`` subgrids of
        consecutive pairs (subgrid n = line-1 APs n, n+1 as A, B; line-2 APs n+1, n as C, D).

        Ids come from the templates, whose only placeholders are ``{road}``, ``{line}`` and
        ``{n}`` (``{n:03d}``: zero-padded to 3 digits). MACs are
        ``{mac_prefix}:LL:ii:ii`` with ``LL`` the ASCII code of the line name and ``ii:ii``
        the index along the line; the default prefix is ``0a:hh:hh``, ``hh:hh`` the first two
        bytes of the BLAKE2b hash of the road id.
    Method:
      type: string
      enum:
      - patent
      - three_point
      - least_squares
      - patent_fixed
      - three_point_fixed
      - least_squares_fixed
      - tracker
      - bayes
      title: Method
      description: How a window becomes a position. ``*_fixed`` variants range with λ0 only.
    PeerOut:
      properties:
        ap_id:
          type: string
          title: Ap Id
        samples:
          type: integer
          title: Samples
          description: Samples the reference heard from this peer.
        t_bar:
          anyOf:
          - type: number
          - type: 'null'
          title: T Bar
          description: 'T̄: filtered RSSI (dBm) when the peer was used.'
        lambda:
          anyOf:
          - type: number
          - type: 'null'
          title: Lambda
          description: λ of this peer when it was used.
      type: object
      required:
      - ap_id
      - samples
      - t_bar
      - lambda
      title: PeerOut
    Point:
      properties:
        bbox:
          anyOf:
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 4
            minItems: 4
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 6
            minItems: 6
          - type: 'null'
          title: Bbox
        type:
          type: string
          const: Point
          title: Type
        coordinates:
          anyOf:
          - $ref: '#/components/schemas/Position2D'
          - $ref: '#/components/schemas/Position3D'
          title: Coordinates
      type: object
      required:
      - type
      - coordinates
      title: Point
      description: Point Model
    Position2D:
      prefixItems:
      - type: number
        title: Longitude
      - type: number
        title: Latitude
      type: array
      maxItems: 2
      minItems: 2
    Position3D:
      prefixItems:
      - type: number
        title: Longitude
      - type: number
        title: Latitude
      - type: number
        title: Altitude
      type: array
      maxItems: 3
      minItems: 3
    RoadCreate:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        name:
          type: string
          maxLength: 200
          pattern: ^[^\x00-\x1f\x7f]*$
          title: Name
          description: Human-readable name (no control characters).
          default: ''
        origin_x:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: Origin X
          description: Site-frame coordinate (m).
          default: 0.0
        origin_y:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: Origin Y
          description: Site-frame coordinate (m).
          default: 0.0
        heading_deg:
          type: number
          maximum: 360.0
          minimum: -360.0
          title: Heading Deg
          description: Travel direction, degrees counter-clockwise from site +x.
          default: 0.0
      additionalProperties: false
      type: object
      required:
      - id
      title: RoadCreate
      description: |-
        A straight road. Road-frame ``s`` runs along the heading from the origin, ``t`` to
        its left (m).
    RoadOut:
      properties:
        id:
          type: string
          title: Id
        name:
          type: string
          title: Name
        origin_x:
          type: number
          title: Origin X
        origin_y:
          type: number
          title: Origin Y
        heading_deg:
          type: number
          title: Heading Deg
      type: object
      required:
      - id
      - name
      - origin_x
      - origin_y
      - heading_deg
      title: RoadOut
    RoadUpdate:
      properties:
        name:
          type: string
          maxLength: 200
          pattern: ^[^\x00-\x1f\x7f]*$
          title: Name
          description: Human-readable name (no control characters).
        origin_x:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: Origin X
          description: Site-frame coordinate (m).
        origin_y:
          type: number
          maximum: 10000000.0
          minimum: -10000000.0
          title: Origin Y
          description: Site-frame coordinate (m).
        heading_deg:
          type: number
          maximum: 360.0
          minimum: -360.0
          title: Heading Deg
          description: Travel direction, degrees counter-clockwise from site +x.
      additionalProperties: false
      type: object
      title: RoadUpdate
      description: Fields to change; absent fields keep their value.
    SiteBody:
      properties:
        anchor:
          anyOf:
          - $ref: '#/components/schemas/Anchor'
          - type: 'null'
      additionalProperties: false
      type: object
      required:
      - anchor
      title: SiteBody
      description: 'The site: its anchor, or null for a site that is not geo-referenced.'
    SubgridCreate:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        road_id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Road Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        ap_ids:
          prefixItems:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          type: array
          maxItems: 4
          minItems: 4
          title: Ap Ids
          description: The subgrid's four APs in A, B, C, D order (docs/algorithm.md).
        a_dbm:
          type: number
          maximum: 20.0
          minimum: -120.0
          title: A Dbm
          description: 'A: RSSI at 1 m (dBm).'
          examples:
          - -40.0
        lambda0:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lambda0
          description: 'λ0: configured path-loss exponent, used until a calibration is accepted.'
          examples:
          - 2.7
        reference:
          type: string
          enum:
          - A
          - B
          - C
          - D
          title: Reference
          description: Label of the calibration's reference AP.
          default: A
        order:
          type: integer
          maximum: 1000000.0
          minimum: 0.0
          title: Order
          description: Place along the road (tie-break).
          default: 0
      additionalProperties: false
      type: object
      required:
      - id
      - road_id
      - ap_ids
      - a_dbm
      - lambda0
      title: SubgridCreate
      description: 'Four APs of one road: A, B on one line in travel order, C across from B, D from A.'
    SubgridOut:
      properties:
        id:
          type: string
          title: Id
        road_id:
          type: string
          title: Road Id
        ap_ids:
          prefixItems:
          - type: string
          - type: string
          - type: string
          - type: string
          type: array
          maxItems: 4
          minItems: 4
          title: Ap Ids
        a_dbm:
          type: number
          title: A Dbm
        lambda0:
          type: number
          title: Lambda0
        reference:
          type: string
          title: Reference
        order:
          type: integer
          title: Order
        lambda_current:
          anyOf:
          - type: number
          - type: 'null'
          title: Lambda Current
          description: Last accepted calibration (stored), if any.
        lambda_updated_at:
          anyOf:
          - type: number
          - type: 'null'
          title: Lambda Updated At
          description: When it was accepted (s since the epoch).
        lambda_in_force:
          anyOf:
          - type: number
          - type: 'null'
          title: Lambda In Force
          description: The λ this centre ranges with now; null if it does not position it.
      type: object
      required:
      - id
      - road_id
      - ap_ids
      - a_dbm
      - lambda0
      - reference
      - order
      - lambda_current
      - lambda_updated_at
      - lambda_in_force
      title: SubgridOut
    SubgridUpdate:
      properties:
        road_id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Road Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        ap_ids:
          prefixItems:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          type: array
          maxItems: 4
          minItems: 4
          title: Ap Ids
          description: The subgrid's four APs in A, B, C, D order (docs/algorithm.md).
        a_dbm:
          type: number
          maximum: 20.0
          minimum: -120.0
          title: A Dbm
          description: 'A: RSSI at 1 m (dBm).'
          examples:
          - -40.0
        lambda0:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lambda0
          description: 'λ0: configured path-loss exponent, used until a calibration is accepted.'
          examples:
          - 2.7
        reference:
          type: string
          enum:
          - A
          - B
          - C
          - D
          title: Reference
          description: Label of the calibration's reference AP.
        order:
          type: integer
          maximum: 1000000.0
          minimum: 0.0
          title: Order
          description: Place along the road (tie-break).
      additionalProperties: false
      type: object
      title: SubgridUpdate
      description: |-
        Fields to change; absent fields keep their value. A new λ0 restarts calibration
        from it (the stored current λ is cleared).
    SurveyAP:
      oneOf:
      - properties:
          x:
            type: number
          y:
            type: number
          lat:
            type: 'null'
          lon:
            type: 'null'
        required:
        - x
        - y
      - properties:
          lat:
            type: number
          lon:
            type: number
          x:
            type: 'null'
          y:
            type: 'null'
        required:
        - lat
        - lon
      properties:
        x:
          anyOf:
          - type: number
            maximum: 10000000.0
            minimum: -10000000.0
            description: Site-frame coordinate (m).
          - type: 'null'
          title: X
        y:
          anyOf:
          - type: number
            maximum: 10000000.0
            minimum: -10000000.0
            description: Site-frame coordinate (m).
          - type: 'null'
          title: Y
        lat:
          anyOf:
          - type: number
            maximum: 90.0
            minimum: -90.0
            description: WGS84 latitude (°).
          - type: 'null'
          title: Lat
        lon:
          anyOf:
          - type: number
            maximum: 180.0
            minimum: -180.0
            description: WGS84 longitude (°).
          - type: 'null'
          title: Lon
        id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        mac:
          type: string
          pattern: ^(?:[0-9A-Fa-f]{2}(?::[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{2}(?:-[0-9A-Fa-f]{2}){5}|[0-9A-Fa-f]{12})$
          title: Mac
          description: 'MAC address: colon, dash or bare hex; served in lower-case colon form.'
          examples:
          - 0a:1b:9e:4c:00:03
      additionalProperties: false
      type: object
      required:
      - id
      - mac
      title: SurveyAP
      description: 'One surveyed AP: its id, its radio''s MAC and its position.'
    SurveyBody:
      properties:
        name:
          anyOf:
          - type: string
            maxLength: 200
            pattern: ^[^\x00-\x1f\x7f]*$
            description: Human-readable name (no control characters).
          - type: 'null'
          title: Name
        origin:
          $ref: '#/components/schemas/SurveyPoint'
        heading_deg:
          type: number
          maximum: 360.0
          minimum: -360.0
          title: Heading Deg
          description: Travel direction, degrees counter-clockwise from site +x.
        aps:
          items:
            $ref: '#/components/schemas/SurveyAP'
          type: array
          maxItems: 10000
          minItems: 4
          title: Aps
        subgrids:
          items:
            $ref: '#/components/schemas/SurveySubgrid'
          type: array
          maxItems: 10000
          minItems: 1
          title: Subgrids
        replace:
          type: boolean
          title: Replace
          description: Replace the road's APs and subgrids if it has any (else 409); its calibration history
            is kept.
          default: false
      additionalProperties: false
      type: object
      required:
      - origin
      - heading_deg
      - aps
      - subgrids
      title: SurveyBody
      description: |-
        A road as surveyed: its frame (origin, heading), every AP with its MAC and position,
        and its subgrids. The road is created if it does not exist.
    SurveyPoint:
      oneOf:
      - properties:
          x:
            type: number
          y:
            type: number
          lat:
            type: 'null'
          lon:
            type: 'null'
        required:
        - x
        - y
      - properties:
          lat:
            type: number
          lon:
            type: number
          x:
            type: 'null'
          y:
            type: 'null'
        required:
        - lat
        - lon
      properties:
        x:
          anyOf:
          - type: number
            maximum: 10000000.0
            minimum: -10000000.0
            description: Site-frame coordinate (m).
          - type: 'null'
          title: X
        y:
          anyOf:
          - type: number
            maximum: 10000000.0
            minimum: -10000000.0
            description: Site-frame coordinate (m).
          - type: 'null'
          title: Y
        lat:
          anyOf:
          - type: number
            maximum: 90.0
            minimum: -90.0
            description: WGS84 latitude (°).
          - type: 'null'
          title: Lat
        lon:
          anyOf:
          - type: number
            maximum: 180.0
            minimum: -180.0
            description: WGS84 longitude (°).
          - type: 'null'
          title: Lon
      additionalProperties: false
      type: object
      title: SurveyPoint
      description: |-
        A surveyed position: site-frame ``x``, ``y`` (m) or WGS84 ``lat``, ``lon`` (°, the
        site must be anchored), one pair and not both.
    SurveySubgrid:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
          title: Id
          description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
          examples:
          - L-0003
        ap_ids:
          prefixItems:
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          - type: string
            pattern: ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$
            description: '1-64 characters: letters, digits, ''_'', ''.'', ''-'' (not first).'
            examples:
            - L-0003
          type: array
          maxItems: 4
          minItems: 4
          title: Ap Ids
          description: The subgrid's four APs in A, B, C, D order (docs/algorithm.md).
        a_dbm:
          type: number
          maximum: 20.0
          minimum: -120.0
          title: A Dbm
          description: 'A: RSSI at 1 m (dBm).'
          examples:
          - -40.0
        lambda0:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lambda0
          description: 'λ0: configured path-loss exponent, used until a calibration is accepted.'
          examples:
          - 2.7
        reference:
          type: string
          enum:
          - A
          - B
          - C
          - D
          title: Reference
          description: Label of the calibration's reference AP.
          default: A
        order:
          anyOf:
          - type: integer
            maximum: 1000000.0
            minimum: 0.0
            description: Place along the road (tie-break).
          - type: 'null'
          title: Order
      additionalProperties: false
      type: object
      required:
      - id
      - ap_ids
      - a_dbm
      - lambda0
      title: SurveySubgrid
      description: |-
        Four surveyed APs of the road in A, B, C, D order, with the radio model to start
        from; ``order`` is the subgrid's place along the road (default: its place in the list).
    TrackOut:
      properties:
        mac:
          type: string
          title: Mac
        fixes:
          items:
            $ref: '#/components/schemas/FixOut'
          type: array
          title: Fixes
          description: Oldest first.
        truncated:
          type: boolean
          title: Truncated
          description: 'More fixes match: ask again from the last one''s ts.'
      type: object
      required:
      - mac
      - fixes
      - truncated
      title: TrackOut
    VehicleCollection:
      properties:
        bbox:
          anyOf:
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 4
            minItems: 4
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 6
            minItems: 6
          - type: 'null'
          title: Bbox
        type:
          type: string
          const: FeatureCollection
          title: Type
        features:
          items:
            $ref: '#/components/schemas/VehicleFeature'
          type: array
          title: Features
      type: object
      required:
      - type
      - features
      title: VehicleCollection
      description: The vehicles seen recently, as a GeoJSON FeatureCollection (RFC 7946).
    VehicleFeature:
      properties:
        bbox:
          anyOf:
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 4
            minItems: 4
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 6
            minItems: 6
          - type: 'null'
          title: Bbox
        type:
          type: string
          const: Feature
          title: Type
        geometry:
          anyOf:
          - $ref: '#/components/schemas/Point'
          - type: 'null'
        properties:
          anyOf:
          - $ref: '#/components/schemas/VehicleProperties'
          - type: 'null'
        id:
          anyOf:
          - type: integer
          - type: number
          - type: string
          - type: 'null'
          title: Id
      type: object
      required:
      - type
      - geometry
      - properties
      title: VehicleFeature
      description: |-
        One vehicle: a GeoJSON Point (longitude, latitude) and its latest fix's properties;
        the feature's ``id`` is its MAC (or pseudonym).
    VehicleList:
      properties:
        now:
          type: number
          title: Now
          description: The centre's clock as it answered (s).
        since:
          type: number
          title: Since
          description: Vehicles with a fix since then (s).
        stale_after_s:
          type: number
          title: Stale After S
          description: 'A vehicle no AP has heard for longer than this (s) is stale: the tracker no longer
            predicts it (the centre''s predict_for_s).'
        vehicles:
          items:
            $ref: '#/components/schemas/FixOut'
          type: array
          title: Vehicles
          description: Latest fix of each vehicle, by MAC.
        stale:
          items:
            type: string
          type: array
          title: Stale
          description: 'MACs of the listed vehicles that are stale: their latest fix made from readings
            (not predicted) is older than stale_after_s.'
      type: object
      required:
      - now
      - since
      - stale_after_s
      - vehicles
      - stale
      title: VehicleList
    VehicleProperties:
      properties:
        mac:
          type: string
          title: Mac
        ts:
          type: number
          title: Ts
          description: Mean capture time of the fix's window (s since the epoch).
        method:
          type: string
          title: Method
        road_id:
          type: string
          title: Road Id
        subgrid_id:
          type: string
          title: Subgrid Id
        case:
          type: string
          title: Case
        k:
          type: integer
          title: K
        position:
          type: string
          enum:
          - filtered
          - fix
          title: Position
          description: 'Where the Point is: the tracker''s estimate when there is one, else the fix.'
        s:
          anyOf:
          - type: number
          - type: 'null'
          title: S
          description: Along the road of the Point (m).
        t:
          anyOf:
          - type: number
          - type: 'null'
          title: T
          description: Left of the road's heading of the Point (m).
        std_m:
          anyOf:
          - type: number
          - type: 'null'
          title: Std M
          description: The Point's uncertainty (m), when known.
        speed:
          anyOf:
          - type: number
          - type: 'null'
          title: Speed
          description: m/s, with the tracker.
        heading_deg:
          anyOf:
          - type: number
          - type: 'null'
          title: Heading Deg
          description: Direction of travel, degrees clockwise from north, with the tracker.
        predicted:
          type: boolean
          title: Predicted
          description: Nobody heard the vehicle in the fix's window.
        recovered:
          type: boolean
          title: Recovered
      type: object
      required:
      - mac
      - ts
      - method
      - road_id
      - subgrid_id
      - case
      - k
      - position
      - s
      - t
      - std_m
      - speed
      - heading_deg
      - predicted
      - recovered
      title: VehicleProperties
      description: A vehicle's latest fix, as a GeoJSON Feature's properties.
    WebSocketHealth:
      properties:
        clients:
          type: integer
          title: Clients
          description: Connected now.
          default: 0
        connected:
          type: integer
          title: Connected
          description: Accepted since start.
          default: 0
        refused:
          type: integer
          title: Refused
          description: 'Refused: token or filters.'
          default: 0
        sent:
          type: integer
          title: Sent
          default: 0
        dropped:
          type: integer
          title: Dropped
          description: Fixes dropped for slow clients.
          default: 0
        queued:
          type: integer
          title: Queued
          default: 0
        queue_size:
          type: integer
          title: Queue Size
          description: Queue bound per client.
          default: 0
      type: object
      title: WebSocketHealth
    ZenohHealth:
      properties:
        enabled:
          type: boolean
          title: Enabled
        mode:
          anyOf:
          - type: string
          - type: 'null'
          title: Mode
        session_open:
          type: boolean
          title: Session Open
          default: false
        routers:
          type: integer
          title: Routers
          description: Routers the session is connected to.
          default: 0
        peers:
          type: integer
          title: Peers
          description: Peers the session is connected to.
          default: 0
        clients:
          type: integer
          title: Clients
          description: Clients (agents) connected to it.
          default: 0
        subscriptions:
          type: integer
          title: Subscriptions
          description: Observation keys subscribed.
          default: 0
        batches_received:
          type: integer
          title: Batches Received
          default: 0
        queue_depth:
          type: integer
          title: Queue Depth
          description: Batches waiting to be ingested.
          default: 0
        queue_capacity:
          type: integer
          title: Queue Capacity
          default: 0
        queue_dropped:
          type: integer
          title: Queue Dropped
          description: 'Batches dropped: too large, or the queue full (below).'
          default: 0
        queue_dropped_too_large:
          type: integer
          title: Queue Dropped Too Large
          description: Of those, batches larger than zenoh_max_batch_bytes.
          default: 0
        queue_dropped_full:
          type: integer
          title: Queue Dropped Full
          description: Of those, batches that found zenoh_queue_size waiting.
          default: 0
        queue_dropped_bytes:
          type: integer
          title: Queue Dropped Bytes
          description: Of those, batches that would exceed zenoh_queue_bytes.
          default: 0
        queue_bytes:
          type: integer
          title: Queue Bytes
          description: Payload bytes waiting to be ingested.
          default: 0
        queue_bytes_capacity:
          type: integer
          title: Queue Bytes Capacity
          default: 0
        batches_missed:
          type: integer
          title: Batches Missed
          description: Batches lost beyond the agents' recovery caches.
          default: 0
        queue_expired:
          type: integer
          title: Queue Expired
          description: 'Batches dropped unread: they waited in the queue until every window they could
            feed had closed (a centre that fell behind).'
          default: 0
        fixes_offered:
          type: integer
          title: Fixes Offered
          description: Fixes handed to the publisher.
          default: 0
        puts:
          type: integer
          title: Puts
          description: Fixes and probe commands put.
          default: 0
        publish_queue:
          type: integer
          title: Publish Queue
          default: 0
        publish_dropped:
          type: integer
          title: Publish Dropped
          default: 0
        publish_errors:
          type: integer
          title: Publish Errors
          default: 0
        probes_sent:
          type: integer
          title: Probes Sent
          description: Probe commands sent to APs.
          default: 0
      type: object
      required:
      - enabled
      title: ZenohHealth
      description: 'The zenoh bus: its session and counters (all 0 when zenoh is off).'
  securitySchemes:
    bearer:
      type: http
      description: An API token from the centre's settings (read_tokens or write_tokens).
      scheme: bearer
    token:
      type: apiKey
      description: The same token as a query parameter, for clients that cannot set headers.
      in: query
      name: token
tags:
- name: registry
  description: Roads, APs and subgrids.
- name: calibration
  description: λ calibration history; calibrate now.
- name: vehicles
  description: Latest fixes and tracks.
- name: ingest
  description: Observation batches over HTTP.
- name: health
  description: Is the centre working?
x-websockets:
  /v1/ws/positions:
    description: 'The live feed. Authentication as for REST reads (Authorization: Bearer, or ?token= for
      browsers); a refused client is closed with 1008 before the handshake completes. Each message is
      a JSON text: one fix (batch=fix, the default) or one window''s fixes for this client (batch=window).
      A client too slow to read loses its oldest messages, counted in /v1/health and /metrics.'
    parameters:
      mac: Only this vehicle's fixes (a MAC in any common notation, or its pseudonym).
      road: Only this road's fixes.
      recovered: 'true: recovered fixes too (windows positioned after a restart).'
      batch: 'fix (default): one message per fix; window: one per window.'
      token: A read token, for clients that cannot set a header.
    messages:
      fix: &id001
        $ref: '#/components/schemas/FixOut'
      window:
        type: object
        required:
        - window
        - fixes
        properties:
          window:
            type: integer
            description: The window's index, floor(ts / window length).
          fixes:
            type: array
            items: *id001

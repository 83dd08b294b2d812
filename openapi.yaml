openapi: 3.1.0
info:
  title: rfidloc
  summary: Networked RFID localisation service (wire contract v1)
  version: 0.1.0
paths:
  /api/v1/health:
    get:
      tags:
      - health
      summary: Health
      description: The process answers.
      operationId: health_api_v1_health_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown site, entity or path
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/ready:
    get:
      tags:
      - health
      summary: Ready
      description: 'Engine running and (when enabled) the Zenoh session open; ``storage``
        is false while

        SQLite writes fail (ingestion goes on in memory, so readiness does not depend
        on it).'
      operationId: ready_api_v1_ready_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ready'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown site, entity or path
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Service Unavailable
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ready'
  /api/v1/sites:
    get:
      tags:
      - sites
      summary: List Sites
      description: Every loaded site.
      operationId: list_sites_api_v1_sites_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SiteList'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown site, entity or path
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer: []
      - query_token: []
  /api/v1/sites/{site}:
    get:
      tags:
      - sites
      summary: Get Site
      description: The site document.
      operationId: get_site_api_v1_sites__site__get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Site'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
    put:
      tags:
      - sites
      summary: Put Site
      description: 'Create or replace a site; estimators whose config is unchanged
        keep their state.


        The answer says what the service derived from the document (each HF robot''s
        detection

        disc in the tag plane) and names any deprecated field it uses. Rules the schema
        cannot

        state answer 422 naming the field: the document''s ``name`` is the path''s
        site, a

        lattice holds at most 1,000,000 tags, an EPC appears once per floor map, and
        the

        estimators'' own site checks (e.g. a UHF sweep needs a transmit power).'
      operationId: put_site_api_v1_sites__site__put
      security:
      - bearer: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          description: site name (a key chunk)
          title: Site
        description: site name (a key chunk)
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/Site'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SitePut'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown site, entity or path
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Request Entity Too Large
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unprocessable Entity
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
    delete:
      tags:
      - sites
      summary: Delete Site
      description: Delete a site with its history and snapshots.
      operationId: delete_site_api_v1_sites__site__delete
      security:
      - bearer: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          description: site name (a key chunk)
          title: Site
        description: site name (a key chunk)
      responses:
        '204':
          description: Successful Response
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/floor-plan:
    get:
      tags:
      - sites
      summary: Floor Plan
      description: Where the site's floor plan lies in the site frame, and its image's
        URL.
      operationId: floor_plan_api_v1_sites__site__floor_plan_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FloorPlanInfo'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/floor-plan.png:
    get:
      tags:
      - sites
      summary: Floor Plan Png
      description: The site's floor plan image (PNG; an occupancy map in RViz's greys).
      operationId: floor_plan_png_api_v1_sites__site__floor_plan_png_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            image/png: {}
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/close:
    post:
      tags:
      - sites
      summary: Close Site
      description: 'Close every open sampling period and sweep once the work queued
        before has run, as

        the estimators'' idle timers would (a replay''s end: a site with ``clock:
        replay`` has no

        idle timer, docs/replay.md); their poses are published as usual.'
      operationId: close_site_api_v1_sites__site__close_post
      security:
      - bearer: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          description: site name (a key chunk)
          title: Site
        description: site name (a key chunk)
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SiteClosed'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities:
    get:
      tags:
      - entities
      summary: List Entities
      description: 'Every estimated entity: kind, estimator, status, last update.
        With ``mirror_poses``

        also the other instances'' entities that have published a pose (``updates``
        null: they

        are counted where they are estimated).'
      operationId: list_entities_api_v1_sites__site__entities_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EntityList'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/poses:
    get:
      tags:
      - entities
      summary: Latest Poses
      description: The latest pose of every entity that has one.
      operationId: latest_poses_api_v1_sites__site__poses_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: kinds
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: comma-separated robot,object,tag
          title: Kinds
        description: comma-separated robot,object,tag
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response Latest Poses Api V1 Sites  Site  Poses Get
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown site, entity or path
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities/{entity_id}/pose:
    get:
      tags:
      - entities
      summary: Entity Pose
      description: The latest pose of one robot, object or tag (``{robot}/tags/{EPC}``).
      operationId: entity_pose_api_v1_sites__site__entities__entity_id__pose_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: entity_id
        in: path
        required: true
        schema:
          type: string
          title: Entity Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PoseMessage'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities/{entity_id}/history:
    get:
      tags:
      - entities
      summary: History
      description: 'Poses of one entity, oldest first (``t_update`` in [from, to]),
        the newest ``limit``

        of those stored in SQLite and those computed but not written yet (a read writes

        nothing), streamed as they are read.'
      operationId: history_api_v1_sites__site__entities__entity_id__history_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: entity_id
        in: path
        required: true
        schema:
          type: string
          title: Entity Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: from
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: unix s or ISO 8601
          title: From
        description: unix s or ISO 8601
      - name: to
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: unix s or ISO 8601
          title: To
        description: unix s or ISO 8601
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          description: 'the newest this many poses of [from, to]; at most RFIDLOC_HISTORY_LIMIT_MAX
            (default 10,000) per request: page with from and to'
          default: 1000
          title: Limit
        description: 'the newest this many poses of [from, to]; at most RFIDLOC_HISTORY_LIMIT_MAX
          (default 10,000) per request: page with from and to'
      - name: format
        in: query
        required: false
        schema:
          enum:
          - json
          - csv
          type: string
          default: json
          title: Format
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response History Api V1 Sites  Site  Entities  Entity Id  History
                  Get
            text/csv: {}
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/history:
    get:
      tags:
      - entities
      summary: Site History
      description: 'Poses of every entity of the site, oldest first (``t_update``
        in [from, to]): what the

        dashboard replays on its time slider. ``csv`` adds ``entity_id`` and ``kind``
        to the

        entity history''s columns; ``geojson`` is a FeatureCollection of Points in
        site metres

        (not WGS84: the collection''s ``frame`` member says so), one per pose.'
      operationId: site_history_api_v1_sites__site__history_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: from
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: unix s or ISO 8601
          title: From
        description: unix s or ISO 8601
      - name: to
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: unix s or ISO 8601
          title: To
        description: unix s or ISO 8601
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          description: the newest this many poses of [from, to] (see the entity's)
          default: 10000
          title: Limit
        description: the newest this many poses of [from, to] (see the entity's)
      - name: kinds
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: comma-separated robot,object,tag
          title: Kinds
        description: comma-separated robot,object,tag
      - name: format
        in: query
        required: false
        schema:
          enum:
          - json
          - csv
          - geojson
          type: string
          default: json
          title: Format
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response Site History Api V1 Sites  Site  History Get
            text/csv: {}
            application/geo+json: {}
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities/{entity_id}/particles:
    get:
      tags:
      - entities
      summary: Particles
      description: 'The particle set of a particle-filter estimator, evenly downsampled
        (another

        instance''s, asked over Zenoh, on a sharded service).'
      operationId: particles_api_v1_sites__site__entities__entity_id__particles_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: entity_id
        in: path
        required: true
        schema:
          type: string
          title: Entity Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: max
        in: query
        required: false
        schema:
          type: integer
          maximum: 100000
          minimum: 1
          description: downsample to at most this
          default: 500
          title: Max
        description: downsample to at most this
      - name: estimator
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: 'which estimator of the entity (a robot may run two): a registered
            estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
          enum:
          - hf_mcl
          - uhf_tag_pf
          - map_match
          - fixed_tag
          - phase_track
          title: Estimator
        description: 'which estimator of the entity (a robot may run two): a registered
          estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Particles'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities/{entity_id}/initial_pose:
    post:
      tags:
      - entities
      summary: Initial Pose
      description: Restart the estimator around a known pose (robots' MCL).
      operationId: initial_pose_api_v1_sites__site__entities__entity_id__initial_pose_post
      security:
      - bearer: []
      parameters:
      - name: entity_id
        in: path
        required: true
        schema:
          type: string
          title: Entity Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: estimator
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: 'which estimator of the entity (a robot may run two): a registered
            estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
          enum:
          - hf_mcl
          - uhf_tag_pf
          - map_match
          - fixed_tag
          - phase_track
          title: Estimator
        description: 'which estimator of the entity (a robot may run two): a registered
          estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/InitialPose'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response Initial Pose Api V1 Sites  Site  Entities  Entity
                  Id  Initial Pose Post
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities/{entity_id}/relocalise:
    post:
      tags:
      - entities
      summary: Relocalise
      description: 'Global relocalisation: forget the pose, spread the hypotheses
        over the whole map.'
      operationId: relocalise_api_v1_sites__site__entities__entity_id__relocalise_post
      security:
      - bearer: []
      parameters:
      - name: entity_id
        in: path
        required: true
        schema:
          type: string
          title: Entity Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: estimator
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: 'which estimator of the entity (a robot may run two): a registered
            estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
          enum:
          - hf_mcl
          - uhf_tag_pf
          - map_match
          - fixed_tag
          - phase_track
          title: Estimator
        description: 'which estimator of the entity (a robot may run two): a registered
          estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response Relocalise Api V1 Sites  Site  Entities  Entity Id  Relocalise
                  Post
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/entities/{entity_id}/reset:
    post:
      tags:
      - entities
      summary: Reset
      description: Restart the estimator from its configured prior.
      operationId: reset_api_v1_sites__site__entities__entity_id__reset_post
      security:
      - bearer: []
      parameters:
      - name: entity_id
        in: path
        required: true
        schema:
          type: string
          title: Entity Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: estimator
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: 'which estimator of the entity (a robot may run two): a registered
            estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
          enum:
          - hf_mcl
          - uhf_tag_pf
          - map_match
          - fixed_tag
          - phase_track
          title: Estimator
        description: 'which estimator of the entity (a robot may run two): a registered
          estimator kind (hf_mcl, uhf_tag_pf, map_match, fixed_tag, phase_track)'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response Reset Api V1 Sites  Site  Entities  Entity Id  Reset
                  Post
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/robots/{robot_id}/tags:
    get:
      tags:
      - entities
      summary: Robot Tags
      description: Latest estimates of the tags a robot tracks, in the robot frame.
      operationId: robot_tags_api_v1_sites__site__robots__robot_id__tags_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: robot_id
        in: path
        required: true
        schema:
          type: string
          title: Robot Id
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/PoseMessage'
                title: Response Robot Tags Api V1 Sites  Site  Robots  Robot Id  Tags
                  Get
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/robots/{robot_id}/tags/{epc}:
    get:
      tags:
      - entities
      summary: Robot Tag
      description: Latest estimate of one tag relative to a robot.
      operationId: robot_tag_api_v1_sites__site__robots__robot_id__tags__epc__get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: robot_id
        in: path
        required: true
        schema:
          type: string
          title: Robot Id
      - name: epc
        in: path
        required: true
        schema:
          type: string
          title: Epc
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PoseMessage'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '421':
          description: Estimated by another instance (sharded service)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: The instance estimating it did not answer
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/reads:
    post:
      tags:
      - reads
      summary: Post Reads
      description: 'One read round or a batch (array): a batch is one UHF sweep (docs/wire-contract.md).


        A round of a reader the site does not have, or out of time order, answers
        422 with

        the drop''s reason (the site decides what is known, so the schema cannot).'
      operationId: post_reads_api_v1_sites__site__reads_post
      security:
      - bearer: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ReadsAccepted'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Request Entity Too Large
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unprocessable Entity
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              oneOf:
              - $ref: '#/components/schemas/ReadRound'
              - type: array
                items:
                  $ref: '#/components/schemas/ReadRound'
                minItems: 1
  /api/v1/sites/{site}/zones:
    get:
      tags:
      - events
      summary: Zones
      description: 'The site''s zones as a GeoJSON FeatureCollection (coordinates
        in site metres, ``crs:

        local``), each with its settings and the entities inside it now.'
      operationId: zones_api_v1_sites__site__zones_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ZoneCollection'
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /api/v1/sites/{site}/events:
    get:
      tags:
      - events
      summary: Events
      description: 'Events of the site with ``t`` in [start, end], oldest first (the
        newest ``limit``):

        each with ``type``, ``entity``, ``zone``, ``t``, ``probability`` and the pose
        that caused

        it. ``?format=csv`` or ``Accept: text/csv``: the columns ``t, type, entity,
        kind, zone,

        zone_kind, probability, x, y, id``.'
      operationId: events_api_v1_sites__site__events_get
      security:
      - bearer: []
      - query_token: []
      parameters:
      - name: site
        in: path
        required: true
        schema:
          type: string
          title: Site
      - name: start
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: unix s or ISO 8601
          title: Start
        description: unix s or ISO 8601
      - name: end
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: unix s or ISO 8601
          title: End
        description: unix s or ISO 8601
      - name: type
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: 'comma-separated event types (default: every type)'
          title: Type
        description: 'comma-separated event types (default: every type)'
      - name: entity
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            minLength: 1
            maxLength: 300
          - type: 'null'
          title: Entity
      - name: zone
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            minLength: 1
            maxLength: 128
          - type: 'null'
          title: Zone
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          description: the newest this many of [start, end]; at most RFIDLOC_HISTORY_LIMIT_MAX
          default: 1000
          title: Limit
        description: the newest this many of [start, end]; at most RFIDLOC_HISTORY_LIMIT_MAX
      - name: format
        in: query
        required: false
        schema:
          anyOf:
          - enum:
            - json
            - csv
            type: string
          - type: 'null'
          description: 'csv: one event a row (also with Accept: text/csv)'
          title: Format
        description: 'csv: one event a row (also with Accept: text/csv)'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: array
                items:
                  $ref: '#/components/schemas/EventMessage'
                title: Response Events Api V1 Sites  Site  Events Get
            text/csv: {}
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /metrics:
    get:
      tags:
      - metrics
      summary: Metrics
      description: Prometheus text exposition of this instance's registry.
      operationId: metrics_metrics_get
      responses:
        '200':
          description: Prometheus text format
          content:
            text/plain; version=1.0.0; charset=utf-8: {}
        '400':
          description: 'Bad request: a body that does not parse, or a Host not answered
            here'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: Missing or wrong bearer token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: Unknown site, entity or path
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Invalid parameters or body
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: Not ready, or SQLite unavailable (full or locked); retry later
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
components:
  schemas:
    AntennaRef:
      properties:
        reader:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Reader
        antenna:
          type: integer
          minimum: 1.0
          title: Antenna
      additionalProperties: false
      type: object
      required:
      - reader
      - antenna
      title: AntennaRef
      description: A reader's antenna port.
    AntennaSpec:
      properties:
        port:
          type: integer
          minimum: 1.0
          title: Port
          description: LLRP AntennaID
        pose:
          $ref: '#/components/schemas/Pose2D'
        pattern:
          anyOf:
          - oneOf:
            - $ref: '#/components/schemas/PatchPattern'
            - $ref: '#/components/schemas/TabulatedPattern'
            discriminator:
              propertyName: kind
              mapping:
                patch: '#/components/schemas/PatchPattern'
                tabulated: '#/components/schemas/TabulatedPattern'
          - type: 'null'
          title: Pattern
          description: 'gain pattern (core.antenna); None: the estimator''s default'
        detection_sphere_radius_m:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Detection Sphere Radius M
          description: 'HF: radius R of the detection sphere (Mi eq. 5), centred the
            MCL''s detection_centre_depth_m below the antenna; the disc it cuts in
            the tag plane is smaller the higher the antenna is (site validation reports
            that disc)'
        detection_radius_m:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Detection Radius M
          description: 'deprecated: the former name of detection_sphere_radius_m,
            read as it'
          deprecated: true
        gain_offset_db:
          type: number
          title: Gain Offset Db
          description: 'UHF: gain offset g_a of the reader''s rssi_model, dB'
          default: 0.0
        boresight_offset_deg:
          type: number
          maximum: 180.0
          minimum: -180.0
          title: Boresight Offset Deg
          description: 'UHF: the antenna''s calibrated aim less pose.theta (yaw, left
            +), deg; every estimator that models RSSI takes the boresight as pose.theta
            plus this'
          default: 0.0
        residual_field:
          anyOf:
          - $ref: '#/components/schemas/ResidualField'
          - type: 'null'
          description: 'UHF, fixed antennas: a Gaussian process of the calibrated
            model''s mean residuals at surveyed tag positions (core.residual_field;
            rfidloc calibrate --residual-field writes it); used by fixed_tag''s residual_field
            variants only'
      additionalProperties: false
      type: object
      required:
      - port
      title: AntennaSpec
      description: One antenna port of a reader, posed in its mount frame (world or
        robot).
    DropReason:
      type: string
      enum:
      - not_utf8
      - malformed_json
      - oversized
      - wrong_version
      - non_finite
      - invalid_field
      - key_mismatch
      - unknown_site
      - unknown_reader
      - unknown_robot
      - unknown_antenna
      - bad_key
      - out_of_order
      - seq_jump
      - duplicate
      - stale
      - future
      - queue_full
      - estimator_error
      - other_instance
      - unauthenticated
      - wrong_signer
      - revoked_key
      - rate_limited
      title: DropReason
      description: Why an incoming payload was dropped (the label of the drop counter).
    Entity:
      properties:
        entity_id:
          type: string
          title: Entity Id
        kind:
          type: string
          title: Kind
        estimator:
          type: string
          title: Estimator
        variant:
          type: string
          title: Variant
        status:
          type: string
          title: Status
        updates:
          anyOf:
          - type: integer
          - type: 'null'
          title: Updates
          description: updates applied here; null for another instance's entity (mirror_poses)
        last_update:
          anyOf:
          - type: number
          - type: 'null'
          title: Last Update
      additionalProperties: false
      type: object
      required:
      - entity_id
      - kind
      - estimator
      - variant
      - status
      - updates
      - last_update
      title: Entity
    EntityList:
      properties:
        site:
          type: string
          title: Site
        entities:
          items:
            $ref: '#/components/schemas/Entity'
          type: array
          title: Entities
      additionalProperties: false
      type: object
      required:
      - site
      - entities
      title: EntityList
    EstimatorSpec:
      properties:
        kind:
          type: string
          enum:
          - hf_mcl
          - uhf_tag_pf
          - map_match
          - fixed_tag
          - phase_track
          title: Kind
          description: an estimator kind (rfidloc.estimation)
        variant:
          type: string
          title: Variant
          description: '''faithful'' or a site variant''s name'
          default: faithful
        params:
          additionalProperties: true
          type: object
          title: Params
      additionalProperties: false
      type: object
      required:
      - kind
      title: EstimatorSpec
      description: Which estimator runs, which variant, and overrides of its config
        fields.
    EventMessage:
      properties:
        v:
          type: integer
          const: 1
          title: V
          default: 1
        id:
          type: string
          title: Id
          description: unique id of the event
        site:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Site
        type:
          type: string
          enum:
          - entered
          - exited
          - dwell
          - moved
          - appeared
          - lost
          title: Type
        t:
          type: number
          title: T
          description: t_update of the pose that caused it (unix seconds)
        entity:
          type: string
          title: Entity
          description: robot or object id, or a tag's EPC
        kind:
          type: string
          enum:
          - robot
          - object
          - tag
          title: Kind
        zone:
          anyOf:
          - type: string
          - type: 'null'
          title: Zone
          description: the zone (entered, exited, dwell), else null
        zone_kind:
          anyOf:
          - type: string
          - type: 'null'
          title: Zone Kind
        probability:
          anyOf:
          - type: number
          - type: 'null'
          title: Probability
          description: 'entered, exited, dwell: probability that the entity is inside
            the zone; moved: chi-square(2) probability of the displacement; appeared,
            lost: null'
        duration_s:
          anyOf:
          - type: number
          - type: 'null'
          title: Duration S
          description: 'dwell, exited: how long the entity had been inside'
        distance_m:
          anyOf:
          - type: number
          - type: 'null'
          title: Distance M
          description: 'moved: how far its mean moved'
        pose:
          $ref: '#/components/schemas/PoseMessage'
          description: the pose that caused the event
      type: object
      required:
      - id
      - site
      - type
      - t
      - entity
      - kind
      - zone
      - probability
      - pose
      title: EventMessage
      description: 'An event published by the service on ``events/{zone}/{entity}``
        (``{zone}`` is ``_``

        for events of no zone: appeared, lost, moved); docs/zones.md.'
    FixedTagSpec:
      properties:
        epc:
          type: string
          pattern: ^[0-9A-Fa-f]{4,64}$
          title: Epc
        observed_by:
          items:
            type: string
            pattern: ^[A-Za-z0-9_.:-]{1,128}$
          type: array
          title: Observed By
          description: 'fixed UHF readers whose antennas read it (empty: every fixed
            UHF reader)'
        bounds:
          anyOf:
          - prefixItems:
            - type: number
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 4
            minItems: 4
          - type: 'null'
          title: Bounds
          description: 'x_min, y_min, x_max, y_max of the search, m; None: the bounding
            box of the observing antennas'
        estimator:
          $ref: '#/components/schemas/EstimatorSpec'
      additionalProperties: false
      type: object
      required:
      - epc
      title: FixedTagSpec
      description: 'A tag localised in the world from the reads of fixed antennas
        (its EPC is its entity

        id, as the truth files name a tag).'
    FloorDisc:
      properties:
        robot_id:
          type: string
          title: Robot Id
        radius_m:
          type: number
          title: Radius M
          description: radius of the detection disc in the tag plane
        sphere_radius_m:
          type: number
          title: Sphere Radius M
          description: R, the detection sphere's radius
        antenna_height_m:
          type: number
          title: Antenna Height M
          description: h_a, the antennas' height above the floor
        centre_depth_m:
          type: number
          title: Centre Depth M
          description: h_c, the sphere centre's depth below h_a
        tag_height_m:
          type: number
          title: Tag Height M
          description: z_tag, the floor tags' height
      additionalProperties: false
      type: object
      required:
      - robot_id
      - radius_m
      - sphere_radius_m
      - antenna_height_m
      - centre_depth_m
      - tag_height_m
      title: FloorDisc
      description: 'Where an HF robot''s readers detect floor tags: the disc the detection
        sphere (Mi eq. 5)

        cuts in the tag plane, radius sqrt(R^2 - (h_a - h_c - z_tag)^2), as its MCL
        uses it.'
    FloorMap:
      anyOf:
      - properties:
          tags:
            minItems: 1
        required:
        - tags
      - properties:
          lattice:
            type: object
        required:
        - lattice
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Id
        tags:
          items:
            $ref: '#/components/schemas/FloorTag'
          type: array
          title: Tags
        lattice:
          anyOf:
          - $ref: '#/components/schemas/Lattice'
          - type: 'null'
      additionalProperties: false
      type: object
      required:
      - id
      title: FloorMap
      description: 'Floor tags for HF MCL: an explicit list, a lattice, or both (the
        schema''s ``anyOf``);

        every EPC once (a rule JSON Schema cannot state).'
    FloorPlan:
      oneOf:
      - required:
        - image
      - required:
        - nav2_map
      properties:
        image:
          anyOf:
          - type: string
          - type: 'null'
          title: Image
          description: PNG or PGM image, beside the site file
        nav2_map:
          anyOf:
          - type: string
          - type: 'null'
          title: Nav2 Map
          description: a Nav2/ROS map.yaml
        resolution_m:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Resolution M
          description: metres per pixel
        origin:
          prefixItems:
          - type: number
          - type: number
          - type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Origin
          description: '[x, y, yaw] of the lower-left pixel corner'
          default:
          - 0.0
          - 0.0
          - 0.0
        opacity:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Opacity
          description: how opaque it is drawn
          default: 1.0
      additionalProperties: false
      type: object
      title: FloorPlan
      description: 'An image drawn under the dashboard''s map, placed in the site
        frame as ROS places a map

        (map_server''s ``map.yaml``): ``origin`` is the pose of the image''s lower-left
        pixel

        corner, x and y in metres and yaw in radians, ``resolution_m`` the size of
        a pixel.

        Either ``image`` with its placement, or ``nav2_map``, a Nav2/ROS ``map.yaml``
        whose

        occupancy image is shown as RViz shows it (occupied black, free white, unknown
        grey, by

        its ``negate``, ``occupied_thresh`` and ``free_thresh``). Paths are relative
        to the site

        file and stay inside its folder; only a site file loaded at start-up (``--site``)
        can

        name one (a document sent over the API cannot make the service read files).'
    FloorPlanInfo:
      properties:
        url:
          type: string
          title: Url
          description: the PNG
        width_px:
          type: integer
          title: Width Px
        height_px:
          type: integer
          title: Height Px
        resolution_m:
          type: number
          exclusiveMinimum: 0.0
          title: Resolution M
          description: metres per pixel
        origin:
          prefixItems:
          - type: number
          - type: number
          - type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Origin
          description: '[x, y, yaw] of the image''s lower-left pixel corner, site
            frame'
        opacity:
          type: number
          title: Opacity
      additionalProperties: false
      type: object
      required:
      - url
      - width_px
      - height_px
      - resolution_m
      - origin
      - opacity
      title: FloorPlanInfo
      description: Where the site's floor plan image lies in the site frame (docs/maps.md).
    FloorTag:
      properties:
        epc:
          type: string
          pattern: ^[0-9A-Fa-f]{4,64}$
          title: Epc
        x:
          type: number
          title: X
        y:
          type: number
          title: Y
        z:
          type: number
          title: Z
          default: 0.0
      additionalProperties: false
      type: object
      required:
      - epc
      - x
      - y
      title: FloorTag
      description: A floor tag at a known world position.
    Health:
      properties:
        status:
          type: string
          const: ok
          title: Status
          default: ok
        version:
          type: string
          title: Version
      additionalProperties: false
      type: object
      required:
      - version
      title: Health
    InitialPose:
      properties:
        x:
          type: number
          title: X
          description: m, site frame
        y:
          type: number
          title: Y
          description: m, site frame
        theta:
          type: number
          title: Theta
          description: rad
          default: 0.0
        std:
          anyOf:
          - prefixItems:
            - type: number
              exclusiveMinimum: 0.0
            - type: number
              exclusiveMinimum: 0.0
            - type: number
              exclusiveMinimum: 0.0
            type: array
            maxItems: 3
            minItems: 3
          - type: 'null'
          title: Std
          description: 'spread (m, m, rad), each > 0; None: the estimator''s default'
      additionalProperties: false
      type: object
      required:
      - x
      - y
      title: InitialPose
      description: 'A known pose (site frame) to restart around; finite numbers only,
        on the entity''s

        map (the estimator refuses a pose off it with 422).'
    Lattice:
      oneOf:
      - properties:
          spacing_m:
            type: number
          density_per_m2:
            type: 'null'
        required:
        - spacing_m
      - properties:
          density_per_m2:
            type: number
          spacing_m:
            type: 'null'
        required:
        - density_per_m2
      properties:
        origin_x:
          type: number
          title: Origin X
          default: 0.0
        origin_y:
          type: number
          title: Origin Y
          default: 0.0
        nx:
          type: integer
          minimum: 1.0
          title: Nx
          description: columns (along x)
        ny:
          type: integer
          minimum: 1.0
          title: Ny
          description: rows (along y)
        spacing_m:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Spacing M
        density_per_m2:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Density Per M2
          description: pitch 1/sqrt(density)
        z:
          type: number
          title: Z
          default: 0.0
        epc_prefix:
          anyOf:
          - type: string
            pattern: ^[0-9A-Fa-f]{0,56}$
          - type: 'null'
          title: Epc Prefix
          description: hex digits before the tag number (default F100)
        order:
          type: string
          enum:
          - x_fastest
          - y_fastest
          - serpentine_x
          - serpentine_y
          title: Order
          description: 'how tags are numbered: x_fastest (n = j*nx + i), y_fastest
            (n = i*ny + j), serpentine_x (x fastest, odd rows in -x), serpentine_y
            (y fastest, odd columns in -y)'
          default: x_fastest
        first_index:
          type: integer
          minimum: 0.0
          title: First Index
          description: number of the first tag, column and row (e.g. 1)
          default: 0
        epc_pattern:
          anyOf:
          - type: string
          - type: 'null'
          title: Epc Pattern
          description: 'instead of epc_prefix: a format string over {i} (column),
            {j} (row) and {n} (number in order), hex text and fields of fixed width,
            e.g. ''F1{j:03d}{i:03d}'' or ''E200{n:06X}'''
      additionalProperties: false
      type: object
      required:
      - nx
      - ny
      title: Lattice
      description: 'A square lattice of floor tags: column ``i`` along x, row ``j``
        along y.


        Exactly one of ``spacing_m`` and ``density_per_m2`` (the schema''s ``oneOf``);
        at most

        1,000,000 tags (``nx * ny``, a rule JSON Schema cannot state).


        EPCs are ``epc_prefix`` + the tag''s number in ``order`` in hex (at least
        4 digits), or

        ``epc_pattern`` filled in for each tag.'
    MovedSpec:
      properties:
        chi2:
          type: number
          exclusiveMinimum: 0.0
          title: Chi2
          description: 'default: chi-square(2) at 0.999'
          default: 13.82
        min_m:
          type: number
          minimum: 0.0
          title: Min M
          description: and moved at least this far
          default: 0.0
        confirm:
          type: integer
          minimum: 1.0
          title: Confirm
          description: poses in a row beyond it
          default: 3
      additionalProperties: false
      type: object
      title: MovedSpec
      description: 'When a static entity (object, tag) counts as ``moved``: the squared
        Mahalanobis

        distance of its mean''s displacement, under the sum of the two poses'' x-y
        covariances,

        above ``chi2`` on ``confirm`` poses in a row (not lost, after it appeared),
        and at least

        ``min_m``.'
    MultiPolygonGeometry:
      properties:
        type:
          type: string
          const: MultiPolygon
          title: Type
        coordinates:
          items:
            items:
              items:
                prefixItems:
                - type: number
                - type: number
                type: array
                maxItems: 2
                minItems: 2
              type: array
            type: array
          type: array
          minItems: 1
          title: Coordinates
      additionalProperties: false
      type: object
      required:
      - type
      - coordinates
      title: MultiPolygonGeometry
      description: 'A GeoJSON MultiPolygon (RFC 7946 3.1.7): polygons as in :class:`PolygonGeometry`.'
    ObjectSpec:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Id
        tags:
          items:
            $ref: '#/components/schemas/ObjectTag'
          type: array
          minItems: 3
          title: Tags
        observed_by:
          $ref: '#/components/schemas/AntennaRef'
        path_loss:
          anyOf:
          - $ref: '#/components/schemas/PathLossModel'
          - type: 'null'
          description: 'log-distance model (core.pathloss); None: the observing reader''s
            rssi_model, else the estimator default'
        estimator:
          $ref: '#/components/schemas/EstimatorSpec'
      additionalProperties: false
      type: object
      required:
      - id
      - tags
      - observed_by
      title: ObjectSpec
      description: An object localised by the map matcher from one fixed antenna's
        RSSI.
    ObjectTag:
      properties:
        epc:
          type: string
          pattern: ^[0-9A-Fa-f]{4,64}$
          title: Epc
        x:
          type: number
          title: X
        y:
          type: number
          title: Y
      additionalProperties: false
      type: object
      required:
      - epc
      - x
      - y
      title: ObjectTag
      description: 'A tag on an object, at (x, y) in the object frame (Saab: tag 1
        is the pivot).'
    Particles:
      properties:
        entity_id:
          type: string
          title: Entity Id
        n:
          type: integer
          title: N
        xy:
          items:
            items:
              type: number
            type: array
          type: array
          title: Xy
        theta:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Theta
        w:
          items:
            type: number
          type: array
          title: W
      additionalProperties: false
      type: object
      required:
      - entity_id
      - n
      - xy
      - theta
      - w
      title: Particles
    PatchPattern:
      properties:
        kind:
          type: string
          const: patch
          title: Kind
          default: patch
        boresight_gain_dbi:
          type: number
          maximum: 40.0
          minimum: -20.0
          title: Boresight Gain Dbi
          default: 8.5
        hpbw_h_deg:
          type: number
          maximum: 360.0
          exclusiveMinimum: 0.0
          title: Hpbw H Deg
          default: 70.0
        hpbw_v_deg:
          type: number
          maximum: 180.0
          exclusiveMinimum: 0.0
          title: Hpbw V Deg
          default: 50.0
        front_back_db:
          type: number
          maximum: 80.0
          minimum: 0.0
          title: Front Back Db
          default: 20.0
      additionalProperties: false
      type: object
      title: PatchPattern
      description: 'Parametric patch pattern: Gaussian-in-dB main lobe floored at
        boresight - FB.


        ``G(az, el) = G0 - min(12 (az/HPBW_h)^2 + 12 (el/HPBW_v)^2, FB)`` in dB.'
    PathLossModel:
      properties:
        p_r_d0_dbm:
          type: number
          title: P R D0 Dbm
          default: -40.0
        d0_m:
          type: number
          exclusiveMinimum: 0.0
          title: D0 M
          default: 1.0
        q:
          type: number
          exclusiveMinimum: 0.0
          title: Q
          default: 2.0
        angle_loss:
          oneOf:
          - $ref: '#/components/schemas/QuadraticLoss'
          - $ref: '#/components/schemas/PiecewiseLoss'
          - $ref: '#/components/schemas/TabulatedLoss'
          title: Angle Loss
          discriminator:
            propertyName: kind
            mapping:
              piecewise: '#/components/schemas/PiecewiseLoss'
              quadratic: '#/components/schemas/QuadraticLoss'
              tabulated: '#/components/schemas/TabulatedLoss'
        reflectors:
          items:
            $ref: '#/components/schemas/Reflector'
          type: array
          title: Reflectors
          description: 'plane reflectors (multipath); empty: eq. 4 alone'
          default: []
        frequency_mhz:
          type: number
          exclusiveMinimum: 0.0
          title: Frequency Mhz
          description: carrier for the multipath term when a read has no channel
          default: 915.0
      additionalProperties: false
      type: object
      title: PathLossModel
      description: 'Parameters of eq. 4: ``P_r(d0)`` [dBm], ``d0`` [m], exponent ``q``,
        ``L_D`` model, and

        optional plane reflectors whose paths add to the direct one coherently (multipath).'
    PiecewiseLoss:
      properties:
        kind:
          type: string
          const: piecewise
          title: Kind
          default: piecewise
        flat_half_width_deg:
          type: number
          minimum: 0.0
          title: Flat Half Width Deg
          default: 30.0
        coeff_db_per_deg2:
          type: number
          minimum: 0.0
          title: Coeff Db Per Deg2
          default: 0.0022
      additionalProperties: false
      type: object
      title: PiecewiseLoss
      description: 'Section VI: ``L_D = 0`` for ``|phi| <= flat``, ``c * phi_deg^2``
        dB beyond.'
    PolygonGeometry:
      properties:
        type:
          type: string
          const: Polygon
          title: Type
        coordinates:
          items:
            items:
              prefixItems:
              - type: number
              - type: number
              type: array
              maxItems: 2
              minItems: 2
            type: array
          type: array
          minItems: 1
          title: Coordinates
      additionalProperties: false
      type: object
      required:
      - type
      - coordinates
      title: PolygonGeometry
      description: 'A GeoJSON Polygon (RFC 7946 3.1.6): an exterior ring then holes,
        each closed (its last

        position equals its first) with at least 4 positions.'
    Pose2D:
      properties:
        x:
          type: number
          title: X
          default: 0.0
        y:
          type: number
          title: Y
          default: 0.0
        z:
          type: number
          title: Z
          default: 0.0
        theta:
          type: number
          title: Theta
          description: heading / antenna boresight azimuth, rad
          default: 0.0
      additionalProperties: false
      type: object
      title: Pose2D
      description: A planar pose (metres, radians); ``z`` is the height above the
        floor.
    PoseMessage:
      properties:
        v:
          type: integer
          const: 1
          title: V
          default: 1
        site:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Site
        entity_id:
          type: string
          title: Entity Id
          description: robot or object id, or '{robot_id}/tags/{epc}'
        kind:
          type: string
          enum:
          - robot
          - object
          - tag
          title: Kind
        frame:
          type: string
          title: Frame
          description: '''world'' or ''robot/{robot_id}'''
        t:
          anyOf:
          - type: number
          - type: 'null'
          title: T
          description: time of the newest observation used
        t_update:
          type: number
          title: T Update
          description: wall clock when computed (unix seconds)
        x:
          type: number
          title: X
        y:
          type: number
          title: Y
        theta:
          anyOf:
          - type: number
          - type: 'null'
          title: Theta
        cov:
          items:
            items:
              type: number
            type: array
          type: array
          title: Cov
          description: 3x3 covariance over x, y, theta
        range_m:
          anyOf:
          - type: number
          - type: 'null'
          title: Range M
        bearing_rad:
          anyOf:
          - type: number
          - type: 'null'
          title: Bearing Rad
        estimator:
          type: string
          title: Estimator
        variant:
          type: string
          title: Variant
        status:
          type: string
          enum:
          - initialising
          - converged
          - ambiguous
          - lost
          title: Status
        quality:
          additionalProperties:
            type: number
          type: object
          title: Quality
        source_seq:
          anyOf:
          - type: integer
          - type: 'null'
          title: Source Seq
          description: seq of the newest input used
      type: object
      required:
      - site
      - entity_id
      - kind
      - frame
      - t
      - t_update
      - x
      - y
      - theta
      - cov
      - estimator
      - variant
      - status
      title: PoseMessage
      description: A pose published by the service on ``poses/{entity}`` or ``poses/{robot}/tags/{epc}``.
    Problem:
      properties:
        detail:
          anyOf:
          - type: string
          - items:
              additionalProperties: true
              type: object
            type: array
          - additionalProperties: true
            type: object
          title: Detail
      additionalProperties: false
      type: object
      required:
      - detail
      title: Problem
    QuadraticLoss:
      properties:
        kind:
          type: string
          const: quadratic
          title: Kind
          default: quadratic
        coeff_db_per_deg2:
          type: number
          minimum: 0.0
          title: Coeff Db Per Deg2
          default: 0.002
      additionalProperties: false
      type: object
      title: QuadraticLoss
      description: '``L_D(phi) = c * phi_deg^2`` dB (Example 1: ``c = 2e-3``).'
    ReaderSpec:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Id
        band:
          type: string
          enum:
          - uhf
          - hf
          title: Band
          default: uhf
        robot:
          anyOf:
          - type: string
            pattern: ^[A-Za-z0-9_.:-]{1,128}$
          - type: 'null'
          title: Robot
          description: robot it is mounted on
        frequency_mhz:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Frequency Mhz
          description: 'carrier; None: the estimator''s default'
        cable_loss_db:
          anyOf:
          - type: number
            maximum: 0.0
          - type: 'null'
          title: Cable Loss Db
          description: cable gain, dB (negative = loss, Deyle's CL)
        power_levels_dbm:
          items:
            type: number
          type: array
          title: Power Levels Dbm
          description: UHF transmit power sweep, dBm
        antennas:
          items:
            $ref: '#/components/schemas/AntennaSpec'
          type: array
          minItems: 1
          title: Antennas
        rssi_model:
          anyOf:
          - $ref: '#/components/schemas/RssiModel'
          - type: 'null'
          description: 'calibrated RSSI model (core.pathloss.RssiModel, rfidloc calibrate);
            None: each estimator''s default'
        phase_offsets_rad:
          anyOf:
          - additionalProperties:
              additionalProperties:
                type: number
              type: object
            type: object
          - type: 'null'
          title: Phase Offsets Rad
          description: 'calibrated phase offset per antenna port (key: the port) and
            channel (MHz), rad: phase = 4 pi d f / c + offset (mod 2 pi)'
      additionalProperties: false
      type: object
      required:
      - id
      - antennas
      title: ReaderSpec
      description: 'A reader: fixed in the world (``robot`` unset) or mounted on a
        robot.'
    ReadsAccepted:
      properties:
        accepted:
          type: integer
          title: Accepted
        dropped:
          items:
            $ref: '#/components/schemas/RoundDrop'
          type: array
          title: Dropped
      additionalProperties: false
      type: object
      required:
      - accepted
      - dropped
      title: ReadsAccepted
    Ready:
      properties:
        ready:
          type: boolean
          title: Ready
        engine:
          type: boolean
          title: Engine
        zenoh:
          anyOf:
          - type: boolean
          - type: 'null'
          title: Zenoh
          description: None when Zenoh is disabled
        storage:
          type: boolean
          title: Storage
          description: False while SQLite writes fail (poses are kept in memory meanwhile)
          default: true
        storage_error:
          anyOf:
          - type: string
          - type: 'null'
          title: Storage Error
          description: the last SQLite failure, if failing
        storage_mode:
          type: string
          enum:
          - read-write
          - read-only
          - memory
          title: Storage Mode
          description: 'how the database opened: read-only (or memory) when it could
            not be written at start-up (a full disk); the service then runs in memory'
          default: read-write
        sites:
          items:
            type: string
          type: array
          title: Sites
        instance:
          type: string
          title: Instance
          description: 'this service''s instance id (RFIDLOC_INSTANCE): a supervisor
            that started it with a unique one knows that the service answering is
            its own'
          default: rfidloc
        zenoh_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Zenoh Id
          description: 'the Zenoh session id of this instance (None: Zenoh disabled
            or closed): a Zenoh client can take pose query replies from this session
            only (rfidloc_client ZenohPoses.latest(trusted=...))'
      additionalProperties: false
      type: object
      required:
      - ready
      - engine
      - zenoh
      - sites
      title: Ready
    Reflector:
      properties:
        distance_m:
          type: number
          exclusiveMinimum: 0.0
          title: Distance M
          description: distance of the plane from the antenna, m
        normal_azimuth_deg:
          type: number
          maximum: 180.0
          minimum: -180.0
          title: Normal Azimuth Deg
          description: plane normal from boresight, deg (left +)
          default: 0.0
        normal_elevation_deg:
          type: number
          maximum: 90.0
          minimum: -90.0
          title: Normal Elevation Deg
          description: 'plane normal above horizontal, deg (-90: floor)'
          default: 0.0
        reflection_coeff:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Reflection Coeff
          description: '|Gamma| of the plane'
        reflection_phase_rad:
          type: number
          title: Reflection Phase Rad
          description: arg Gamma (with the fixed path phases), rad
          default: 0.0
      additionalProperties: false
      type: object
      required:
      - distance_m
      - reflection_coeff
      title: Reflector
      description: 'A plane reflector in the antenna''s frame (Deyle et al.''s image
        method, Fig. 3).


        The plane lies ``distance_m`` from the antenna with its normal at ``normal_azimuth_deg``

        from boresight (in the floor plane, positive to the left) and ``normal_elevation_deg``

        above it (-90: a floor or table below the antenna and the tag, 0: a wall).
        The reflected

        field is scaled by ``reflection_coeff * exp(j reflection_phase_rad)``

        (:func:`rfidloc.core.rf.coherent_multipath_db`). A plane fixed to the antenna''s
        frame is

        exact for fixed antennas, and for a moving antenna for planes its motion keeps
        at the

        same place (the floor; a wall parallel to a straight track).'
    ResidualField:
      properties:
        kernel:
          type: string
          const: squared_exponential
          title: Kernel
          default: squared_exponential
        length_scale_m:
          type: number
          exclusiveMinimum: 0.0
          title: Length Scale M
          description: l of eq. 1, m
        variance_db2:
          type: number
          minimum: 0.0
          title: Variance Db2
          description: s^2 of eq. 1, dB^2
        nugget_db2:
          type: number
          exclusiveMinimum: 0.0
          title: Nugget Db2
          description: n^2 of eq. 1, dB^2
        mean_db:
          type: number
          title: Mean Db
          description: mu of eq. 1, dB
          default: 0.0
        points:
          items:
            prefixItems:
            - type: number
            - type: number
            - type: number
            type: array
            maxItems: 3
            minItems: 3
          type: array
          minItems: 1
          title: Points
          description: 'each surveyed point: x, y (world, m) and its mean residual
            (dB, reads less the calibrated model)'
      additionalProperties: false
      type: object
      required:
      - length_scale_m
      - variance_db2
      - nugget_db2
      - points
      title: ResidualField
      description: One antenna's residual field (module docstring, eqs. 1-2), world
        frame.
    RobotSpec:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Id
        floor_map:
          anyOf:
          - type: string
            pattern: ^[A-Za-z0-9_.:-]{1,128}$
          - type: 'null'
          title: Floor Map
          description: floor map its MCL uses
        motion_noise:
          additionalProperties:
            type: number
          type: object
          title: Motion Noise
          description: motion-noise fields of the estimator's config
        estimators:
          items:
            $ref: '#/components/schemas/EstimatorSpec'
          type: array
          minItems: 1
          title: Estimators
        tracked_tags:
          items:
            type: string
            pattern: ^[0-9A-Fa-f]{4,64}$
          type: array
          title: Tracked Tags
          description: 'UHF: EPCs to track (empty: every EPC seen)'
        max_tracked_tags:
          type: integer
          minimum: 1.0
          title: Max Tracked Tags
          default: 256
        sweep_period_s:
          type: number
          minimum: 0.0
          title: Sweep Period S
          description: 'UHF: close a sweep after this long (0: by content)'
          default: 0.0
        hf_period_s:
          type: number
          exclusiveMinimum: 0.0
          title: Hf Period S
          description: HF MCL sampling period (Mi's delta t)
          default: 0.05
      additionalProperties: false
      type: object
      required:
      - id
      - estimators
      title: RobotSpec
      description: 'A robot: its estimators (HF floor-map MCL and/or UHF tag tracking)
        and motion noise.'
    Ros2Entity:
      properties:
        id:
          type: string
          minLength: 1
          title: Id
          description: a robot, object or tag (EPC) of the site
        name:
          anyOf:
          - type: string
            maxLength: 128
            pattern: ^[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)*$
          - type: 'null'
          title: Name
          description: 'its ROS name (topics /{name}/...); None: the id mapped'
        frame:
          type: string
          maxLength: 256
          pattern: ^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$
          title: Frame
          description: 'robots: the frame its UHF tags'' poses are given in'
          default: base_link
        tags:
          type: boolean
          title: Tags
          description: 'robots: publish the poses of their UHF tags, and their 2-sigma
            ellipses as a visualization_msgs/msg/MarkerArray on /{name}/tag_markers'
          default: true
        particles:
          type: integer
          maximum: 100000.0
          minimum: 0.0
          title: Particles
          description: 'publish up to this many particles of its filter with each
            pose, as a geometry_msgs/msg/PoseArray on /{name}/particle_cloud (0: none)'
          default: 0
        odometry:
          type: boolean
          title: Odometry
          description: 'robots: take nav_msgs/msg/Odometry on /{name}/odom as its
            odometry (in place of the project''s odom messages: use one or the other)'
          default: false
        initial_pose:
          type: boolean
          title: Initial Pose
          description: 'robots: take geometry_msgs/msg/PoseWithCovarianceStamped on
            /{name}/initialpose as the initial-pose action'
          default: true
      additionalProperties: false
      type: object
      required:
      - id
      title: Ros2Entity
      description: One entity published to ROS 2 (opt-in), under its ROS name.
    Ros2Spec:
      properties:
        wire:
          type: string
          enum:
          - rmw_zenoh
          - zenoh_bridge_ros2dds
          title: Wire
          description: '''rmw_zenoh'': rmw_zenoh''s key expressions, attachment and
            liveliness tokens; ''zenoh_bridge_ros2dds'': the bridge''s keys (the topic),
            CDR only'
          default: rmw_zenoh
        domain_id:
          anyOf:
          - type: integer
            maximum: 232.0
            minimum: 0.0
          - type: 'null'
          title: Domain Id
          description: 'rmw_zenoh: ROS_DOMAIN_ID (None: 0)'
        distro:
          anyOf:
          - type: string
            enum:
            - humble
            - iron
            - jazzy
            - kilted
          - type: 'null'
          title: Distro
          description: 'rmw_zenoh: the ROS 2 distribution (humble: no type hash; None:
            jazzy)'
        namespace:
          type: string
          maxLength: 256
          pattern: ^(/[A-Za-z][A-Za-z0-9_]*)*$
          title: Namespace
          description: 'rmw_zenoh: the ROS namespace of every topic (e.g. /warehouse);
            zenoh_bridge_ros2dds: the bridge''s key prefix'
          default: ''
        node:
          type: string
          maxLength: 128
          pattern: ^[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)*$
          title: Node
          description: 'rmw_zenoh: the node''s name'
          default: rfidloc
        map_frame:
          type: string
          maxLength: 256
          pattern: ^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$
          title: Map Frame
          description: frame of robots' and objects' poses
          default: map
        entities:
          items:
            $ref: '#/components/schemas/Ros2Entity'
          type: array
          minItems: 1
          title: Entities
          description: the entities published
      additionalProperties: false
      type: object
      required:
      - entities
      title: Ros2Spec
      description: 'ROS 2 output and input over Zenoh: rmw_zenoh''s keys, or zenoh-bridge-ros2dds''s.'
    RoundDrop:
      properties:
        index:
          type: integer
          title: Index
        reason:
          $ref: '#/components/schemas/DropReason'
        detail:
          type: string
          title: Detail
      additionalProperties: false
      type: object
      required:
      - index
      - reason
      - detail
      title: RoundDrop
    RssiModel:
      properties:
        p_r_d0_dbm:
          type: number
          title: P R D0 Dbm
          default: -40.0
        d0_m:
          type: number
          exclusiveMinimum: 0.0
          title: D0 M
          default: 1.0
        q:
          type: number
          exclusiveMinimum: 0.0
          title: Q
          default: 2.0
        angle_loss:
          oneOf:
          - $ref: '#/components/schemas/QuadraticLoss'
          - $ref: '#/components/schemas/PiecewiseLoss'
          - $ref: '#/components/schemas/TabulatedLoss'
          title: Angle Loss
          discriminator:
            propertyName: kind
            mapping:
              piecewise: '#/components/schemas/PiecewiseLoss'
              quadratic: '#/components/schemas/QuadraticLoss'
              tabulated: '#/components/schemas/TabulatedLoss'
        reflectors:
          items:
            $ref: '#/components/schemas/Reflector'
          type: array
          title: Reflectors
          description: 'plane reflectors (multipath); empty: eq. 4 alone'
          default: []
        frequency_mhz:
          type: number
          exclusiveMinimum: 0.0
          title: Frequency Mhz
          description: carrier for the multipath term when a read has no channel
          default: 915.0
        sigma_db:
          type: number
          minimum: 0.0
          title: Sigma Db
          description: shadowing std, dB
          default: 1.0
        channel_offsets_db:
          additionalProperties:
            type: number
          type: object
          title: Channel Offsets Db
          description: channel (MHz) -> offset (dB); missing channels 0
      additionalProperties: false
      type: object
      title: RssiModel
      description: "A reader's calibrated RSSI model: eq. 3 with the terms a real\
        \ installation adds.\n\nThe mean RSSI of tag ``t`` read by antenna ``a`` on\
        \ channel ``f`` is eq. 4 plus the\nmultipath term and three offsets,\n\n \
        \   E[P_r] = P_r(d0) - 10 q log10(d / d0) - L_D(phi) + M_f(d, phi) + g_a +\
        \ tau_t + c_f,\n\nwith ``M_f`` the reflectors' coherent multipath gain at\
        \ the read's channel\n(:meth:`PathLossModel.multipath_db`, 0 without reflectors),\
        \ ``g_a`` the antenna's gain\noffset (``AntennaSpec.gain_offset_db``), ``tau_t``\
        \ the tag's sensitivity offset\n(``Site.tag_offsets_db``) and ``c_f`` the\
        \ channel offset\n(``channel_offsets_db``, MHz -> dB; a channel not listed\
        \ is 0 dB, the average channel when\nthe offsets were fitted with zero mean).\
        \ ``sigma_db`` is the std of ``X_sigma`` in eq. 3."
    Site:
      properties:
        v:
          type: integer
          const: 1
          title: V
          default: 1
        name:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Name
        description:
          type: string
          title: Description
          default: ''
        readers:
          items:
            $ref: '#/components/schemas/ReaderSpec'
          type: array
          title: Readers
        robots:
          items:
            $ref: '#/components/schemas/RobotSpec'
          type: array
          title: Robots
        objects:
          items:
            $ref: '#/components/schemas/ObjectSpec'
          type: array
          title: Objects
        tags:
          items:
            $ref: '#/components/schemas/FixedTagSpec'
          type: array
          title: Tags
          description: tags localised from fixed antennas' reads
        floor_maps:
          items:
            $ref: '#/components/schemas/FloorMap'
          type: array
          title: Floor Maps
        floor_plan:
          anyOf:
          - $ref: '#/components/schemas/FloorPlan'
          - type: 'null'
          description: an image under the dashboard's map (docs/maps.md)
        variants:
          items:
            $ref: '#/components/schemas/VariantSpec'
          type: array
          title: Variants
        tag_offsets_db:
          patternProperties:
            ^[0-9A-Fa-f]{4,64}$:
              type: number
          type: object
          title: Tag Offsets Db
          description: 'per-tag sensitivity offset tau_t of the readers'' rssi_model,
            dB (tags not listed: 0)'
        tag_angle_loss_db:
          patternProperties:
            ^[0-9A-Fa-f]{4,64}$:
              $ref: '#/components/schemas/TabulatedLoss'
          type: object
          title: Tag Angle Loss Db
          description: 'per-tag angle loss L_t(phi) beyond the readers'' L_D, dB (subtracted;
            zero mean over the calibrated tags at each angle; tags not listed: none)'
        tag_patterns:
          patternProperties:
            ^[0-9A-Fa-f]{4,64}$:
              $ref: '#/components/schemas/TagPattern'
          type: object
          title: Tag Patterns
          description: 'per-tag gain pattern (a dipole of given axis, counted twice
            in the backscatter link; core.pathloss.TagPattern), subtracted from the
            readers'' rssi_model; the axis in the world frame for a fixed tag, in
            the object''s frame for a tag of an object (map_match); tags not listed:
            none'
        clock:
          type: string
          enum:
          - wall
          - replay
          title: Clock
          description: '''replay'': a round''s or odometry''s freshness (stale, future)
            is judged against the replay clock it declares (wall time plus its clock_offset_s),
            for a site loaded to replay a log (its queued work is not shed for its
            age, every update publishes its pose, and open periods close on POST /sites/{site}/close,
            not on an idle timer: docs/replay.md); ''wall'': wall time, whatever a
            message declares'
          default: wall
        ros2:
          anyOf:
          - $ref: '#/components/schemas/Ros2Spec'
          - type: 'null'
          description: ROS 2 output (and input) over Zenoh (docs/ros2.md)
        zones:
          items:
            $ref: '#/components/schemas/ZoneSpec'
          type: array
          title: Zones
          description: zones of the site's events (docs/zones.md)
        moved:
          $ref: '#/components/schemas/MovedSpec'
          description: when a static entity counts as moved
      additionalProperties: false
      type: object
      required:
      - name
      title: Site
      description: A whole site. ``name`` is the ``{site}`` key chunk.
    SiteClosed:
      properties:
        name:
          type: string
          title: Name
        estimators:
          type: integer
          title: Estimators
          description: estimators asked to close their open period or sweep
      additionalProperties: false
      type: object
      required:
      - name
      - estimators
      title: SiteClosed
    SiteList:
      properties:
        sites:
          items:
            $ref: '#/components/schemas/SiteSummary'
          type: array
          title: Sites
      additionalProperties: false
      type: object
      required:
      - sites
      title: SiteList
    SitePut:
      properties:
        name:
          type: string
          title: Name
        created:
          type: boolean
          title: Created
        entities:
          type: integer
          title: Entities
        floor_discs:
          items:
            $ref: '#/components/schemas/FloorDisc'
          type: array
          title: Floor Discs
          description: each HF robot's detection disc, derived from the site
        notes:
          items:
            type: string
          type: array
          title: Notes
          description: deprecated field names the document uses
      additionalProperties: false
      type: object
      required:
      - name
      - created
      - entities
      title: SitePut
    SiteSummary:
      properties:
        name:
          type: string
          title: Name
        description:
          type: string
          title: Description
        readers:
          type: integer
          title: Readers
        robots:
          type: integer
          title: Robots
        objects:
          type: integer
          title: Objects
        entities:
          type: integer
          title: Entities
      additionalProperties: false
      type: object
      required:
      - name
      - description
      - readers
      - robots
      - objects
      - entities
      title: SiteSummary
    TabulatedLoss:
      properties:
        kind:
          type: string
          const: tabulated
          title: Kind
          default: tabulated
        angles_deg:
          items:
            type: number
          type: array
          minItems: 2
          title: Angles Deg
        loss_db_values:
          items:
            type: number
          type: array
          minItems: 2
          title: Loss Db Values
        symmetric:
          type: boolean
          title: Symmetric
          default: true
      additionalProperties: false
      type: object
      required:
      - angles_deg
      - loss_db_values
      title: TabulatedLoss
      description: 'A measured pattern: loss in dB at given angles (degrees), linearly
        interpolated.


        With ``symmetric`` the table is indexed by ``|phi|`` (angles must then be
        >= 0); beyond

        the table the end values hold.'
    TabulatedPattern:
      properties:
        kind:
          type: string
          const: tabulated
          title: Kind
          default: tabulated
        azimuth_deg:
          items:
            type: number
          type: array
          minItems: 2
          title: Azimuth Deg
        azimuth_gain_db:
          items:
            type: number
          type: array
          minItems: 2
          title: Azimuth Gain Db
        elevation_deg:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Elevation Deg
        elevation_gain_db:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Elevation Gain Db
      additionalProperties: false
      type: object
      required:
      - azimuth_deg
      - azimuth_gain_db
      title: TabulatedPattern
      description: 'Manufacturer pattern table, interpolated linearly.


        ``azimuth_deg``/``azimuth_gain_db`` is the horizontal-plane cut (absolute
        gain, dBi),

        periodic over 360 degrees. With a vertical cut (``elevation_deg``/``elevation_gain_db``)

        the pattern is separable: ``G(az, el) = H(az) + V(el) - V(0)``, clamped at
        the ends of

        the elevation table; without one the gain does not depend on elevation.'
    TagPattern:
      properties:
        kind:
          type: string
          const: dipole
          title: Kind
          default: dipole
        yaw_deg:
          type: number
          title: Yaw Deg
          description: the tag's axis in the world frame, deg
          default: 0.0
        scale:
          type: number
          minimum: 0.0
          title: Scale
          description: '1: the ideal dipole'
          default: 1.0
        max_loss_db:
          type: number
          exclusiveMinimum: 0.0
          title: Max Loss Db
          description: cap of the two-way loss, dB
          default: 20.0
      additionalProperties: false
      type: object
      title: TagPattern
      description: "A passive tag's own gain pattern, counted twice (forward and backscatter\
        \ link).\n\nA UHF tag is a (bent) dipole; its power gain at angle ``a`` from\
        \ its axis is the\nhalf-wave dipole's ``G(a) = [cos(pi/2 cos a) / sin a]^2``\
        \ (Balanis, *Antenna Theory*,\n3rd ed., Sec. 4.6), 0 dB broadside (``a = 90\
        \ deg``) and a null along the axis. In the\nbackscatter link the tag's gain\
        \ enters once on the way in (the power it harvests) and\nonce on the way out\
        \ (the field it re-radiates), so the received power carries\n``G_tag^2`` (the\
        \ monostatic link budget of Griffin & Durgin 2009, \"Complete link budgets\n\
        for backscatter-radio and RFID systems\", IEEE Antennas Propag. Mag. 51(2):11;\
        \ Nikitin &\nRao 2006, \"Theory and measurement of backscattering from RFID\
        \ tags\", ibid. 48(6):212). The\nloss subtracted from eq. 3 is\n\n    L_tag(a)\
        \ = - scale x 2 x 10 log10 G(a),   capped at ``max_loss_db``,\n\nwith ``a``\
        \ the angle in the floor plane between the tag's axis (``yaw_deg``, world\n\
        frame, modulo 180 deg) and the direction from the tag to the antenna. ``scale``\
        \ is 1 for\nthe ideal dipole; a calibrated ``scale`` < 1 stands for a pattern\
        \ filled in by bending,\nthe antenna's height above the tag plane and depolarisation,\
        \ and the cap for the null\nthat a real tag never reaches. Linear in ``scale``\
        \ given the axis."
    VariantSpec:
      properties:
        name:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Name
        kind:
          type: string
          enum:
          - hf_mcl
          - uhf_tag_pf
          - map_match
          - fixed_tag
          - phase_track
          title: Kind
          description: an estimator kind (rfidloc.estimation)
        params:
          additionalProperties: true
          type: object
          title: Params
      additionalProperties: false
      type: object
      required:
      - name
      - kind
      title: VariantSpec
      description: A named set of estimator parameters that entities can refer to.
    ZoneCollection:
      properties:
        type:
          type: string
          const: FeatureCollection
          title: Type
          default: FeatureCollection
        crs:
          type: string
          const: local
          title: Crs
          default: local
        site:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Site
        features:
          items:
            $ref: '#/components/schemas/ZoneFeature'
          type: array
          title: Features
      additionalProperties: false
      type: object
      required:
      - site
      - features
      title: ZoneCollection
      description: 'A site''s zones as a GeoJSON FeatureCollection. Coordinates are
        site metres in the

        site''s world frame (``crs: local``), not RFC 7946''s WGS84.'
    ZoneFeature:
      properties:
        type:
          type: string
          const: Feature
          title: Type
          default: Feature
        id:
          type: string
          title: Id
        geometry:
          additionalProperties: true
          type: object
          title: Geometry
          description: GeoJSON Polygon or MultiPolygon, site m
        properties:
          $ref: '#/components/schemas/ZoneProperties'
      additionalProperties: false
      type: object
      required:
      - id
      - geometry
      - properties
      title: ZoneFeature
      description: 'One zone as a GeoJSON Feature (``id``: the zone id).'
    ZoneProperties:
      properties:
        name:
          type: string
          title: Name
        kind:
          type: string
          enum:
          - area
          - dock_door
          - shelf
          title: Kind
        dwell_s:
          anyOf:
          - type: number
          - type: 'null'
          title: Dwell S
        exit_delay_s:
          type: number
          title: Exit Delay S
        p_in:
          type: number
          title: P In
        p_out:
          type: number
          title: P Out
        occupants:
          items:
            type: string
          type: array
          title: Occupants
          description: entities inside it now (entered, not exited)
      additionalProperties: false
      type: object
      required:
      - name
      - kind
      - dwell_s
      - exit_delay_s
      - p_in
      - p_out
      - occupants
      title: ZoneProperties
      description: A zone's settings (site document ``zones[]``) and who is inside
        it now.
    ZoneSpec:
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Id
          description: the {zone} key chunk of its events ('_' is reserved)
        name:
          type: string
          maxLength: 200
          title: Name
          description: 'shown name (empty: the id)'
          default: ''
        kind:
          type: string
          enum:
          - area
          - dock_door
          - shelf
          title: Kind
          default: area
        crs:
          type: string
          const: local
          title: Crs
          description: coordinates are site metres (x, y), the site's frame
          default: local
        geometry:
          oneOf:
          - $ref: '#/components/schemas/PolygonGeometry'
          - $ref: '#/components/schemas/MultiPolygonGeometry'
          title: Geometry
          discriminator:
            propertyName: type
            mapping:
              MultiPolygon: '#/components/schemas/MultiPolygonGeometry'
              Polygon: '#/components/schemas/PolygonGeometry'
        dwell_s:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Dwell S
          description: 'a dwell event after this long inside (unset: none)'
        exit_delay_s:
          type: number
          minimum: 0.0
          title: Exit Delay S
          description: exited only once below p_out this long
          default: 0.0
        p_in:
          type: number
          maximum: 1.0
          exclusiveMinimum: 0.0
          title: P In
          description: entered at this probability
          default: 0.7
        p_out:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: P Out
          description: exited below this probability
          default: 0.3
      additionalProperties: false
      type: object
      required:
      - id
      - geometry
      title: ZoneSpec
      description: 'A zone: a GeoJSON Polygon or MultiPolygon whose coordinates are
        site metres in the

        site''s world frame (``crs: local``, as omlox zones; not RFC 7946''s WGS84
        longitude and

        latitude), validated with shapely (closed rings, no self-intersection, an
        area). Events

        (docs/zones.md): ``entered`` once the probability that an entity is inside
        reaches

        ``p_in``, ``exited`` once it stayed below ``p_out`` for ``exit_delay_s``,
        ``dwell`` after

        ``dwell_s`` inside.'
    TagRead:
      description: One tag seen in one inventory round (LLRP TagReportData).
      properties:
        epc:
          description: EPC as hex digits (LLRP EPC-96 / EPCData)
          pattern: ^[0-9A-Fa-f]{4,64}$
          title: Epc
          type: string
        rssi_dbm:
          anyOf:
          - maximum: 100.0
            minimum: -200.0
            type: number
          - type: 'null'
          default: null
          description: LLRP PeakRSSI, dBm
          title: Rssi Dbm
        phase_rad:
          anyOf:
          - maximum: 100.0
            minimum: -100.0
            type: number
          - type: 'null'
          default: null
          description: LLRP RFPhaseAngle, radians
          title: Phase Rad
        channel_mhz:
          anyOf:
          - exclusiveMinimum: 0.0
            maximum: 100000.0
            type: number
          - type: 'null'
          default: null
          description: carrier frequency, MHz
          title: Channel Mhz
        count:
          default: 1
          description: LLRP TagSeenCount within the round
          minimum: 1
          title: Count
          type: integer
      required:
      - epc
      title: TagRead
      type: object
    ReadRound:
      description: One inventory round of one antenna; ``reads`` may be empty (nothing
        seen is news).
      properties:
        v:
          const: 1
          default: 1
          title: V
          type: integer
        reader_id:
          pattern: ^[A-Za-z0-9_.:-]{1,128}$
          title: Reader Id
          type: string
        seq:
          description: per reader, strictly increasing
          minimum: 0
          title: Seq
          type: integer
        t:
          description: unix seconds when the round ended
          title: T
          type: number
        antenna:
          description: LLRP AntennaID (port number, from 1)
          minimum: 1
          title: Antenna
          type: integer
        tx_power_dbm:
          anyOf:
          - maximum: 100.0
            minimum: -100.0
            type: number
          - type: 'null'
          default: null
          description: transmit power of the round (UHF power sweeps need it)
          title: Tx Power Dbm
        reads:
          items:
            $ref: '#/components/schemas/TagRead'
          title: Reads
          type: array
        clock_offset_s:
          anyOf:
          - maximum: 10000000000.0
            minimum: -10000000000.0
            type: number
          - type: 'null'
          default: null
          description: 'replays only: the sender''s replay clock minus its wall clock
            when it published (s); a site with clock ''replay'' judges freshness against
            it, others ignore it'
          title: Clock Offset S
      required:
      - reader_id
      - seq
      - t
      - antenna
      title: ReadRound
      type: object
  securitySchemes:
    bearer:
      type: http
      description: '`Authorization: Bearer <token>`: RFIDLOC_API_TOKEN for writes
        (it reads too), RFIDLOC_READ_TOKEN for reads; needed only when the service
        has that token set'
      scheme: bearer
    query_token:
      type: apiKey
      description: the read token as `?token=`, for clients that cannot set headers
        (browsers' WebSockets, the dashboard); reads only
      in: query
      name: token
